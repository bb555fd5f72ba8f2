"""The experiment configs, as the package ``mpq_cli.conf.experiment`` (the config group
``experiment``): the wheel carries them as package data. No code lives here."""
