# The site's pages. index, setup, modes, grading and api are written by the
# build (lmnet_lib/course/site.py) from README.md and the package; the
# notebooks are the student versions of notebooks/*.ipynb.
format: jb-book
root: index
parts:
  - caption: Getting started
    chapters:
      - file: setup
      - file: modes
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
      - file: api
      - file: grading
