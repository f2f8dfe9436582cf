"""The tiny synthetic ShapeNet-style data the course runs on offline.

Nothing of the paper is here: this is how the stand-in data is made, in the
real datasets' formats, so the paper's code reads it unchanged.

- ``shapes``    procedural furniture meshes (chairs, sofas, tables, ...) with hidden attributes
- ``render``    headless 3D-R2N2-style renderings (EGL)
- ``shapenet``  the ShapeNet renderings + point clouds + splits writer
- ``pix3d``     a synthetic Pix3D (photos, masks, models, pix3d.json)
"""
