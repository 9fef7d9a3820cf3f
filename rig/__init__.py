"""A rig composed: the services wired to a bus, Zenoh and a recorder.

* :mod:`rig.config`: the whole rig config file (each service's sections);
* :mod:`rig.session`: a running daemon with its calibration, Zenoh session,
  recorder, road-load control, servo, live view and control API;
* :mod:`rig.virtual`: the same daemon fed by the simulator (:mod:`sim_hw`), the one
  place that wires the simulator in;
* :mod:`rig.calibrate`: the calibration wizard against a running daemon or a
  virtual rig;
* :mod:`rig.trials`: a study session's trials on the lab rig or the virtual one.
"""
