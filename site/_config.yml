# Jupyter Book 1 configuration of the course website. Build it with
#
#     python -m lmnet_lib.course.site build --out DIR
#
# (see lmnet_lib/course/site.py): the build stages the pages and the student
# version of the notebooks next to a copy of this file, then runs
# `jupyter-book build` on that staging folder. Nothing is executed and
# nothing is fetched from the network at build time.
title: "3D-LMNet from scratch, in PyTorch"
author: "The 3D-LMNet course"
copyright: "2025"
only_build_toc_files: true

execute:
  # The pages show the outputs stored in the notebooks (checked by nbval).
  execute_notebooks: "off"

parse:
  myst_enable_extensions: [colon_fence, dollarmath]

# The repository, in ONE place: the launch buttons (Binder, Colab) of every
# notebook page are made from it. A placeholder until the course is published.
repository:
  url: https://github.com/lmnet-course/3d-lmnet-course
  branch: main
  path_to_book: ""

launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: https://mybinder.org
  colab_url: https://colab.research.google.com

html:
  use_repository_button: false
  use_edit_page_button: false
  use_issues_button: false

sphinx:
  extra_extensions:
    - sphinx.ext.autodoc
    # Plain-text docstrings shown as written (see its docstring).
    - lmnet_lib.course.site
  config:
    # (jupyter-book adds site/_static and every .css / .js file in it.)
    # MathJax 2.7 in the site's own _static/mathjax (copied there by the
    # build from Debian's libjs-mathjax, through an extra path so that
    # jupyter-book does not add its scripts to every page): equations render
    # offline.
    html_extra_path: [_extra]
    mathjax_path: mathjax/MathJax.js?config=TeX-AMS_CHTML
    # Not the MathJax 3 set-up myst-parser would write.
    myst_update_mathjax: false
    mathjax2_config:
      tex2jax:
        inlineMath: [["\\(", "\\)"]]
        displayMath: [["\\[", "\\]"]]
    autodoc_member_order: bysource
    # Our methods without a docstring of their own (forward, train) show none,
    # not torch's.
    autodoc_inherit_docstrings: false
    autodoc_default_options:
      members: true
      show-inheritance: true
    nitpicky: true
    # Names from other projects (no intersphinx: that would need the network).
    nitpick_ignore_regex:
      - [py:.*, "(torch|numpy|np|scipy|PIL|trimesh|pathlib|collections|typing|dataclasses|argparse|concurrent|enum)\\b.*"]
      # The machinery (not on the API page), e.g. lmnet_lib.utils.cli.DataError as a base class.
      - [py:.*, "lmnet_lib\\.(utils|course|synthetic|pretrained)\\b.*"]
