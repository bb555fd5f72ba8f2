"""How each thesis experiment feeds a learner its experiences and judges it (README
"Protocols", docs/decisions.md D23)."""
