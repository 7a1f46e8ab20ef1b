"""Mitsuba plugins of mi_ellipse, one per module (installed as mi_ellipse.plugins)."""
