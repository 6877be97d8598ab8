"""rmvdkit toolkit: builders that turn public raw downloads into benchmark packs."""
__version__ = "0.1.0"
