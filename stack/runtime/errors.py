"""The error types omnizen raises on bad input, one per kind of input."""


class OmnizenError(Exception):
    """Base class of every error omnizen raises on purpose."""


class ConfigError(OmnizenError):
    """A configuration file or parameter is missing, malformed or out of range.

    The message names the file, the key and what was expected.
    """


class DecodeError(OmnizenError):
    """A message payload could not be decoded or failed schema validation."""
