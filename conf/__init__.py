"""The Hydra config tree, as the package ``mpq_cli.conf``: the wheel carries it as package
data and ``importlib.resources`` finds it, in an installed package and an editable checkout
alike (``mpq_cli.app.CONF_DIR``). No code lives here."""
