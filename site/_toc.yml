# The site's pages. index is written by the build (lmnet_lib/course/site.py)
# from README.md, api from the package, the others are docs/*.md (site.PAGES);
# the notebooks are the student versions of notebooks/*.ipynb.
format: jb-book
root: index
parts:
  - caption: Getting started
    chapters:
      - file: setup
      - file: modes
      - file: shipped-models
  - caption: The course
    chapters:
      - file: notebooks/00_introduction
      - file: notebooks/01_point_sampling
      - file: notebooks/02_autoencoder
      - file: notebooks/03_evaluation_protocol
      - file: notebooks/04_latent_matching
      - file: notebooks/05_diversity_loss
      - file: notebooks/06_diverse_reconstructions
      - file: notebooks/07_pix3d_evaluation
  - caption: Reference
    chapters:
      - file: reproduction
      - file: instructors
      - file: real-data
      - file: performance
      - file: reference
      - file: api
