"""Placeholder: the ellipse_bitmap texture is being written (issues 2, 3)."""


def register():
    pass
