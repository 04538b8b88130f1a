# The documentation site: `mkdocs build --strict` (what .ci/run does) or `mkdocs serve`.
# Needs the `docs` extra: python -m pip install -e ".[docs]". Why MkDocs: docs/architecture.md.
site_name: polypwfs
site_description: Polychromatic pyramid wavefront sensor with an MKID detector
docs_dir: docs
site_dir: site
use_directory_urls: true   # tools/mkdocs_hooks.py writes the notebooks' links for it
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    not_found: warn

theme:
  name: material
  features: [navigation.sections, navigation.indexes, content.code.copy, search.highlight]
  palette:
    - scheme: default
      primary: indigo

# tutorials/*.py are the jupytext sources: tools/mkdocs_hooks.py executes them and adds the
# executed notebooks; the sweep folders of the reproduction are data, not pages
exclude_docs: |
  tutorials/*.py
  results/**/cases/
  results/**/cache/
  *.nc

hooks:
  - tools/mkdocs_hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      include: ["tutorials/*.ipynb"]
      execute: false          # executed by tools/mkdocs_hooks.py (errors fail the build)
      include_source: true    # a download button for the executed notebook
      ignore_h1_titles: false
      cache: false            # the executed notebooks are new at every build
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            extensions:
              - tools/griffe_sphinx_roles.py
            show_source: false
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            merge_init_into_class: true
            docstring_section_style: table
            heading_level: 2
            show_symbol_type_heading: true
            show_symbol_type_toc: true

markdown_extensions:
  - admonition
  - tables
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - tutorials/first_loop.ipynb
      - tutorials/telemetry_optical_gains.ipynb
      - tutorials/mkid_photon_tables.ipynb
      - tutorials/sweep_on_a_cluster.ipynb
  - Paper reproduction: reproduction.md
  - Models:
      - pyramid.md
      - mkid.md
      - bands.md
      - photometry.md
      - atmosphere.md
      - pupil.md
      - dm-and-modes.md
      - psf.md
      - simulation.md
      - optical-gains.md
      - optical-gain-tracking.md
      - noise-and-weights.md
      - modal-gains.md
      - adc.md
      - glass-and-pupils.md
      - star-colour.md
      - ncpa.md
      - segment-phasing.md
      - peers.md
  - Sweeps and studies:
      - sweeps.md
      - studies.md
      - reproduce.md
  - Command line: cli/index.md
  - API reference:
      - api/index.md
      - api/config.md
      - api/simulation.md
      - api/wfs.md
      - api/optical_gain.md
      - api/reconstruction.md
      - api/spectral.md
      - api/sweep.md
      - api/studies.md
      - api/io.md
      - api/plots.md
      - api/more.md
  - Architecture: architecture.md
