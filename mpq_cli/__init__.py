"""mpq: on-line Q-learning with the Moving Prototypes tree approximator."""

__version__ = "0.1.0"
