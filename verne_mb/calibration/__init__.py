"""Kinematic calibration: learn the machine as built from what a laser tracker measures.

The stages (``docs/calibration.md`` explains the method):

* :mod:`~verne_mb.calibration.data`: the plan and measurement CSV files, read
  and checked (a bad value names its row and column);
* :mod:`~verne_mb.calibration.measurement`: the measurement model, the exact
  target positions of the multibody model and their identification Jacobian
  (from :mod:`verne_mb.kinematics.sensitivity`), the tracker frame;
* :mod:`~verne_mb.calibration.fit`: Gauss-Newton on the exact model,
  the rank decision, statistics and the identified model file;
* :mod:`~verne_mb.calibration.plan`: feasible candidate poses and the
  D-optimal exchange;
* :mod:`~verne_mb.calibration.simulate`: measurements of a known machine;
* :mod:`~verne_mb.calibration.study`: machines drawn from the tolerances,
  each measured, fitted and scored at held-out poses against its truth;
* :mod:`~verne_mb.calibration.page`: the page a metrology engineer reads.

Millimetres and degrees in every file; the machine frame of the model (z
down); the tracker frame is the tracker's own (``p_tracker = T p_machine``).
"""
