site_name: nmcompare
site_description: What tangent space does to normal mapping, path traced and checked.
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Scene files: scene-files.md
  - Render and the modes: render.md
  - Validate and the finding: validate.md
  - Assets and libraries: assets.md
  - The relief as geometry: relief.md
  - The effect plan: effect-plan.md
  - Bench: bench.md
  - Materials: materials.md
  - Stability and energy: stability.md
  - The report page: report.md
  - Robustness: robustness.md
  - Architecture: architecture.md
  - Conventions: conventions.md
  - API reference: api.md
  - Measurements: measurements.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - sane_lists
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            separate_signature: true
            show_signature_annotations: true
            members_order: source
            merge_init_into_class: true
