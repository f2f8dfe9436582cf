"""Small utilities every part of the package uses; nothing of the paper here.

- ``cli``         exit codes, one-line errors and checked options of the command lines
- ``fileio``      atomic file writing and hashing
- ``paths``       where the course keeps its cache
- ``validation``  checks of tensors and arguments at the public boundary
- ``download``    fetching and unpacking the real datasets safely
"""
