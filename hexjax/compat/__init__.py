"""Compatibility with third-party libraries: every workaround lives here, and only here."""

from hexjax.compat.brax_jax import ensure_device_put_replicated

__all__ = ["ensure_device_put_replicated"]
