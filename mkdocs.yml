# The documentation site: `make docs` builds it into site/ with warnings as errors
# (`mkdocs build --strict`), and `make test` runs `make docs`. Nothing here needs the network.
site_name: tdcr
site_description: From no model to a learned closed-loop controller for a tendon-driven continuum robot
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/mkdocs_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: readthedocs
  navigation_depth: 3
markdown_extensions:
  - tables
  - mkdocs-click
  - fenced_code
  - attr_list
  - toc:
      permalink: true
      slugify: !!python/object/apply:pymdownx.slugs.slugify
        kwds:
          case: lower
plugins:
  - search
  - autorefs:
      resolve_closest: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          inventories: []
          options:
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_if_no_docstring: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
nav:
  - Overview: index.md
  - Usage: usage.md
  - Command reference: cli.md
  - The twin: twin.md
  - Calibrating the twin: calibration.md
  - The dead-time variant: dead-time.md
  - The two-section twin: two-section.md
  - The plant interface: plant.md
  - Safety layer: safety.md
  - Running on the bench: bench.md
  - System identification: sysid.md
  - Experts and behaviour cloning: experts.md
  - The environment (MDP): environment.md
  - Learners: learners.md
  - Model-predictive control: mpc.md
  - Experiments: experiments.md
  - How much identification: identification-length.md
  - File formats: file-formats.md
  - "Bad input: what is checked": bad-input.md
  - Benchmarks: benchmarks.md
  - Results: benchmarks/RESULTS.md
  - Known limits: limits.md
  - Layout: layout.md
  - Development: development.md
  - API:
      - api/index.md
      - tdcr.plant: api/plant.md
      - tdcr.sysid: api/sysid.md
      - tdcr.experts: api/experts.md
      - tdcr.control: api/control.md
      - tdcr.envs: api/envs.md
      - tdcr.policies: api/policies.md
      - tdcr.sac: api/sac.md
      - tdcr.imitation: api/imitation.md
      - tdcr.apg: api/apg.md
      - tdcr.experiments: api/experiments.md
      - tdcr.report: api/report.md
      - shared helpers: api/shared.md
