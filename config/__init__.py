"""Configuration: shipped YAML files (arm, drivers, controllers, service, trajectories) and the
strict loader that turns them into frozen, typed objects.

``config.schema`` is the generic mapping -> dataclass converter; ``config.files`` reads YAML with
errors that name the file.  Nothing here imports numpy, pyserial or python-can.
"""
