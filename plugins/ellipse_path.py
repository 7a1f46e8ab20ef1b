"""Placeholder: the ellipse_path integrator is being written (issue 4)."""


def register():
    pass
