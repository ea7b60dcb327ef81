# The documentation site: `mkdocs build --strict` (tests/test_docs_build.py runs it in `make test`).
# Built offline: no web fonts (theme.font: false), no plugin that fetches anything at build time.
site_name: sceneadapt
site_description: "Make any text-to-motion diffusion transformer scene-aware, the SceneAdapt way (CaKey and SceneCo adapters)."
docs_dir: docs
exclude_docs: |
  griffe_roles.py
  __pycache__/
strict: true

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/griffe_roles.py:SphinxRoles
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            filters: ["!^_(?!_call__$)"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Get started:
      - Install and quickstart: install.md
      - What make demo runs: demo.md
      - Commands and recipes: usage.md
      - Python API: python.md
  - Your model and data:
      - "Your model: backbones": backbones.md
      - Your data: data.md
  - Generate:
      - Sampling: sampling.md
      - Scenes: scene.md
  - Evaluate:
      - Metrics: metrics.md
      - Evaluation at scale: scale.md
      - "The paper's claims, measured": paper_claims.md
      - Baselines: baselines.md
  - Export and viewing: export.md
  - Develop:
      - Extending: extending.md
      - Architecture: architecture.md
      - Facts the code relies on: facts.md
  - API reference:
      - Pipeline: reference/pipeline.md
      - Stages: reference/stages.md
      - Adapters: reference/adapters.md
      - Backbones: reference/backbones.md
      - Diffusion: reference/diffusion.md
      - Scene: reference/scene.md
      - Metrics: reference/metrics.md
      - Data: reference/datamodules.md
