"""An example autopilot plug-in for marv_jax: :class:`marv_lqr.lqr.ScheduledLQR`."""

from marv_lqr.lqr import LQRGains, ScheduledLQR, lqr_gains

__all__ = ["LQRGains", "ScheduledLQR", "lqr_gains"]
