"""How each thesis experiment feeds a learner its experiences and judges it (DESIGN.md 5b)."""
