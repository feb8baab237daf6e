"""Indoor visible-light positioning (VLP) service."""

__version__ = "0.1.0"
