"""Vision code that several services share (services never import each other).

- `geometry`: pinhole intrinsics, back-projection, lifting, plane normals, projection.
- `segmenters`: the class-agnostic segmenters behind one interface (perception, reconstruction).
"""
