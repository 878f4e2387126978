"""One error hierarchy for the whole project.

Every message says what was wrong, the offending value, and how to fix it. The CLI turns any
``SGNavError`` into a one-line message and a non-zero exit; the HTTP server maps them to 4xx.
"""

from __future__ import annotations


class SGNavError(Exception):
    """Base of every error SGNav raises on purpose."""


class ConfigError(SGNavError, ValueError):
    """A configuration file, scene file or CLI option is invalid."""


class InputError(SGNavError, ValueError):
    """Runtime input (an image, a description, a command, a message) is invalid."""


class ContractError(InputError):
    """A message on the wire does not follow the contract in ``services.contract``."""


class ModelNotFoundError(SGNavError):
    """Model weights are missing; the message says how to obtain them."""


class ServiceUnavailableError(SGNavError):
    """A service this process depends on is down, overloaded or not ready yet."""
