"""Q-function approximators: Moving Prototypes and the baselines it is compared with."""
