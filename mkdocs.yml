# The docs site: `make docs` (mkdocs build --strict into site/). Offline: no web fonts, no CDN.
site_name: kneebrace
site_description: Simulation and iterative learning control of a soft robotic knee brace (ACL)
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  # The notebook in examples/ (docs/getting_started.ipynb links to it), shown with the outputs
  # it was saved with (`make notebook` runs it again); not executed while building.
  - mkdocs-jupyter:
      execute: false
      include_source: true
      include_requirejs: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            docstring_section_style: table
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
nav:
  - Home: index.md
  - Getting started (notebook): getting_started.ipynb
  - Examples: examples.md
  - The model:
      - Model and departures: model.md
      - Laxity: laxity.md
      - Brace: brace.md
      - Calibration: calibration.md
      - Gait: gait.md
      - Controller: controller.md
      - Run conditions and robustness: robustness.md
      - Safety: safety.md
      - Virtual cohort: cohort.md
  - The product:
      - Dashboard: dashboard.md
      - REST API: api.md
      - Security: security.md
  - Architecture: architecture.md
  - API reference:
      - kneebrace: reference/kneebrace.md
      - actuators: reference/kneebrace.actuators.md
      - assessment: reference/kneebrace.assessment.md
      - benchmark: reference/kneebrace.benchmark.md
      - bounds: reference/kneebrace.bounds.md
      - calibration: reference/kneebrace.calibration.md
      - calibration_data: reference/kneebrace.calibration_data.md
      - calibration_joint: reference/kneebrace.calibration_joint.md
      - cli: reference/kneebrace.cli.md
      - control: reference/kneebrace.control.md
      - control.controller: reference/kneebrace.control.controller.md
      - control.ilc: reference/kneebrace.control.ilc.md
      - control.inverse_plant: reference/kneebrace.control.inverse_plant.md
      - control.phase_learning: reference/kneebrace.control.phase_learning.md
      - control.saturation: reference/kneebrace.control.saturation.md
      - cohort: reference/kneebrace.cohort.md
      - cohort.population: reference/kneebrace.cohort.population.md
      - cohort.virtual: reference/kneebrace.cohort.virtual.md
      - cohort.study: reference/kneebrace.cohort.study.md
      - cohort.bounds: reference/kneebrace.cohort.bounds.md
      - cohort.runs: reference/kneebrace.cohort.runs.md
      - cohort.engine: reference/kneebrace.cohort.engine.md
      - cohort.report: reference/kneebrace.cohort.report.md
      - cohort.position: reference/kneebrace.cohort.position.md
      - conditions: reference/kneebrace.conditions.md
      - conventions: reference/kneebrace.conventions.md
      - datasets: reference/kneebrace.datasets.md
      - errors: reference/kneebrace.errors.md
      - experiments: reference/kneebrace.experiments.md
      - experiments.registry: reference/kneebrace.experiments.registry.md
      - experiments.chapter5: reference/kneebrace.experiments.chapter5.md
      - experiments.runner: reference/kneebrace.experiments.runner.md
      - experiments.chatter: reference/kneebrace.experiments.chatter.md
      - experiments.claims: reference/kneebrace.experiments.claims.md
      - experiments.report: reference/kneebrace.experiments.report.md
      - experiments.results: reference/kneebrace.experiments.results.md
      - extrapolation: reference/kneebrace.extrapolation.md
      - gait: reference/kneebrace.gait.md
      - gait_c3d: reference/kneebrace.gait_c3d.md
      - gait_import: reference/kneebrace.gait_import.md
      - gait_motion: reference/kneebrace.gait_motion.md
      - gait_reading: reference/kneebrace.gait_reading.md
      - gait_strides: reference/kneebrace.gait_strides.md
      - geometry: reference/kneebrace.geometry.md
      - kernel: reference/kneebrace.kernel.md
      - kernel._jit: reference/kneebrace.kernel._jit.md
      - kernel.batch: reference/kneebrace.kernel.batch.md
      - kernel.brace: reference/kneebrace.kernel.brace.md
      - kernel.control: reference/kneebrace.kernel.control.md
      - kernel.events: reference/kneebrace.kernel.events.md
      - kernel.inverse_plant: reference/kneebrace.kernel.inverse_plant.md
      - kernel.io: reference/kneebrace.kernel.io.md
      - kernel.laxity: reference/kneebrace.kernel.laxity.md
      - kernel.loop: reference/kneebrace.kernel.loop.md
      - kernel.pack: reference/kneebrace.kernel.pack.md
      - kernel.pam: reference/kneebrace.kernel.pam.md
      - kernel.phase_learning: reference/kneebrace.kernel.phase_learning.md
      - kernel.plant: reference/kneebrace.kernel.plant.md
      - kernel.state: reference/kneebrace.kernel.state.md
      - kernel.supervision: reference/kneebrace.kernel.supervision.md
      - kernel.supervisor: reference/kneebrace.kernel.supervisor.md
      - kernel.warm: reference/kneebrace.kernel.warm.md
      - laxity: reference/kneebrace.laxity.md
      - laxity.curve: reference/kneebrace.laxity.curve.md
      - laxity.interpolation: reference/kneebrace.laxity.interpolation.md
      - laxity.knee: reference/kneebrace.laxity.knee.md
      - laxity.deficient: reference/kneebrace.laxity.deficient.md
      - laxity.cadaver: reference/kneebrace.laxity.cadaver.md
      - laxity.scaling: reference/kneebrace.laxity.scaling.md
      - laxity_report: reference/kneebrace.laxity_report.md
      - live: reference/kneebrace.live.md
      - loop: reference/kneebrace.loop.md
      - metrics: reference/kneebrace.metrics.md
      - model: reference/kneebrace.model.md
      - oracle: reference/kneebrace.oracle.md
      - patient: reference/kneebrace.patient.md
      - plant: reference/kneebrace.plant.md
      - plots: reference/kneebrace.plots.md
      - profile: reference/kneebrace.profile.md
      - reference: reference/kneebrace.reference.md
      - reference_loop: reference/kneebrace.reference_loop.md
      - reference_supervisor: reference/kneebrace.reference_supervisor.md
      - robustness: reference/kneebrace.robustness.md
      - safety: reference/kneebrace.safety.md
      - settings: reference/kneebrace.settings.md
      - simulation: reference/kneebrace.simulation.md
      - tuning: reference/kneebrace.tuning.md
      - version: reference/kneebrace.version.md
