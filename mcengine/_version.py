"""The package version, in a leaf so that any module can read it without importing the
package's public API (``mcengine/__init__.py``)."""

__version__ = "0.1.0"
