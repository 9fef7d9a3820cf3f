"""Discovery run on recordings and on rigs, around the pure engine of
:mod:`pipeline.discovery`.

* :mod:`discovery_service.parallel`: the process pools a discovery's fits run in;
* :mod:`discovery_service.runs`: discovery on a file, or on a virtual-rig recording
  hiding an effect (``--demo``);
* :mod:`discovery_service.active`: the active loop, whatever the rig: baseline,
  experiments, decisions;
* :mod:`discovery_service.virtual` and :mod:`discovery_service.lab`: the two rigs
  the loop records on (the virtual rig hiding a config; a lab rig's live stream, its
  operator making each change).
"""
