"""One exception type for input the library cannot work with.

The recipes catch it and print its message alone (no traceback), so every message must name
the offending key, its value and what is allowed.
"""


class ConfigError(ValueError):
    """A configuration or argument value that cannot work."""


def bad_value(key: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"{key}={value!r} is not allowed: {allowed}")
