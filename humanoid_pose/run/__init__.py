"""A run: what one run learned, as a result, a folder written and read back, a report.

* :mod:`~humanoid_pose.run.learned`: :class:`~humanoid_pose.run.learned.LearnedPose`,
  the result of ``learn_pose`` (frozen, built once);
* :mod:`~humanoid_pose.run.joint_table`, :mod:`~humanoid_pose.run.exports`: the joint
  targets as a table, and the pose and motion in the formats other tools read;
* :mod:`~humanoid_pose.run.folder` writes it (``pose.json``, ``pose.npz``, the video,
  the still, ``report.html`` and its figures) atomically, under a folder lock;
* :mod:`~humanoid_pose.run.schema` describes ``pose.json`` and ``pose.npz``
  (versioned; the pydantic document behind ``pose.schema.json``);
* :mod:`~humanoid_pose.run.load` reads a folder back, every schema version up to
  the current one, each stage as a typed record of :mod:`~humanoid_pose.run.records`;
* :mod:`~humanoid_pose.run.report` draws the report's figures and contact sheets and
  writes the summary table, through :mod:`~humanoid_pose.run.html` (the
  self-contained ``report.html``);
* :mod:`~humanoid_pose.run.runs_index`: the runs under a folder, listed;
  :mod:`~humanoid_pose.run.schemas`: the JSON Schemas the package ships.

The package reads results, never the other way round: it takes the
:class:`~humanoid_pose.run.records.RunResult` protocol (the fields of
:class:`~humanoid_pose.run.learned.LearnedPose`), so the result's one-line ``save``,
``load`` and ``write_report`` can call it without an import loop. Before 0.2 these
modules were ``humanoid_pose.run_folder``, ``run_schema``, ``run_load``,
``run_records`` and ``run_report``; those paths still import, with a
DeprecationWarning, until 0.3.
"""
