"""``mpq report``: the thesis's tables and figures rebuilt from a directory of runs."""
