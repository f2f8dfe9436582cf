"""lmnet_lib: the package behind the 3D-LMNet course notebooks.

One module per concept of the paper (Mandikal et al., BMVC 2018):

- ``geometry``  surface sampling, farthest point sampling, normalisation
- ``metrics``   Chamfer distance, EMD, ICP and the paper's evaluation protocol
- ``shapes``    procedural ShapeNet-style meshes (chairs, sofas, tables, ...)
- ``render``    headless 3D-R2N2-style rendering
- ``data``      the ShapeNet-renderings dataset loader
- ``models``    point encoder, decoder, image encoders
- ``train``     the six training stages
- ``pix3d``     the Pix3D records and preprocessing
- ``exercises`` release and grade the notebook exercises
"""

__version__ = "0.1.0"
