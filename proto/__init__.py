"""The messages of the bus, generated from the `.proto` files beside this one.

Regenerate with ``python -m resem3d.protogen`` after editing a `.proto` file.
"""
