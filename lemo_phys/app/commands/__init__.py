"""``lemo-phys`` commands, one module per stage; each has ``register(app)``."""
