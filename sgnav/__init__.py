"""SGNav: language-grounded semantic target navigation for autonomous surface vehicles."""

__version__ = "0.1.0"
