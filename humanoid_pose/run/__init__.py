"""A run folder: what one run learned, written, read back and reported.

* :mod:`~humanoid_pose.run.folder` writes it (``pose.json``, ``pose.npz``, the video,
  the still, ``report.html`` and its figures) atomically, under a folder lock;
* :mod:`~humanoid_pose.run.schema` describes ``pose.json`` and ``pose.npz``
  (versioned; the pydantic document behind ``pose.schema.json``);
* :mod:`~humanoid_pose.run.load` reads a folder back, every schema version up to
  the current one, each stage as a typed record of :mod:`~humanoid_pose.run.records`;
* :mod:`~humanoid_pose.run.report` draws the report's figures and contact sheets and
  writes the summary table.

The package reads results, never the other way round: it takes the
:class:`~humanoid_pose.run.records.RunResult` protocol (the fields of
:class:`~humanoid_pose.learned.LearnedPose`), so the result's one-line ``save``,
``load`` and ``write_report`` can call it without an import loop. Before 0.2 these
modules were ``humanoid_pose.run_folder``, ``run_schema``, ``run_load``,
``run_records`` and ``run_report``; those paths still import, with a
DeprecationWarning, until 0.3.
"""
