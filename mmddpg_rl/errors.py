"""One exception type for input the library cannot work with.

The recipes catch it and print its message alone (no traceback), so every message must name
the offending key, its value and what is allowed.
"""


class ConfigError(ValueError):
    """A configuration or argument value that cannot work."""


def bad_value(key: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"{key}={value!r} is not allowed: {allowed}")


class RunFailed(RuntimeError):
    """A run that had to stop (diverged, ...): the recipes print the one-line message and
    exit non-zero; the MLflow run is marked FAILED."""


class TrainingDiverged(RunFailed):
    """A loss or a network parameter became NaN or infinite.

    ``seeds``: indices of the diverged seeds among those trained together (``[0]`` alone).
    """

    def __init__(self, message: str, seeds: list[int]):
        super().__init__(message)
        self.seeds = seeds


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, ``docker stop``, a cluster's preemption): the run is marked
    KILLED after a last checkpoint where one could be taken."""

    exit_code = 128 + 15
