"""mpq-chain: an example plugin for mpq. It adds the chain walk (``env=chain``) and linear
Q-learning (``approx=linear``) to ``mpq run`` and ``mpq report`` through the ``mpq.components``
entry points in its pyproject.toml; nothing in mpq names either."""
