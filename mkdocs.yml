# The documentation site: `pip install -c requirements/lock.txt ".[docs]"`, then `mkdocs serve` or
# `mkdocs build --strict` (tests/test_docs.py builds it strictly and runs every ```python block of docs/).
site_name: mixedautonomy
site_description: Self-healing mixed-autonomy traffic - PettingZoo environments over SUMO, a TorchRL recovery controller and a leaderboard
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# Not part of the site: run folders and exports (records, tables, plots, configs of past studies and
# probes), the rendered board's own folder (its tables are on the results page) and the manifest of
# files taken out of the tree. Pages link to them as repository paths in code spans.
exclude_docs: |
  /study/
  /learning/*/
  /leaderboard/
  /MANIFEST_untracked.json
  /_hooks/

# Links between pages and to images fail a strict build when broken; so does a nav entry without its
# page and a snippet whose file is missing (pymdownx.snippets check_paths).
validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Environments: environments.md
  - Paper mapping: paper_mapping.md
  - Faults and metrics: faults_and_metrics.md
  - Training and evaluation: training.md
  - Leaderboard: leaderboard.md
  - Scale-out on Ray: scaleout.md
  - Results:
      - Overview: results.md
      - "Suite v5: what changed and why": suite_v5.md
      - "Learning study, suite v5": learning/study_v5.md
      - "Suite v4 studies (void for v5)": results_v4.md
      - "Suite v4: team-spread study": learning/study_team.md
      - "Suite v4: learning check": learning/README.md
  - Extending:
      - Your own network (from_sumo): from_sumo.md
      - Your own reward and observation: plugins.md
      - Your own fault kind: faults.md
      - Single-agent Gymnasium env: single_agent.md
      - Reading a rendered frame: rendering.md
  - Architecture and contributing: contributing.md
  - Performance: performance.md
  - API reference:
      - mixedautonomy_env: api/mixedautonomy_env.md
      - mixedautonomy_env.rewards: api/rewards.md
      - mixedautonomy_env.observations: api/observations.md
      - mixedautonomy_env.faults: api/faults.md
      - agents.train: api/agents_train.md
      - leaderboard.stats: api/leaderboard_stats.md

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]     # the repository root: mkdocs runs there
      check_paths: true

hooks:
  - docs/_hooks/sphinx_roles.py   # the docstrings' Sphinx roles as code on the API pages

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_root_heading: false
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
