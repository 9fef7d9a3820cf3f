"""The ground floor every ergorig package stands on, and which reads none of them.

What the parts agree on, each fact once: the streams (Zenoh keys, MCAP
channels, their schemas, fields, units and flags: :mod:`contract.streams`),
the nominal drive model every recording carries (:mod:`contract.drive`), the
paper's constants (:mod:`contract.paper`), the typed configuration base and
loader (:mod:`contract.config`) and the one exception root
(:mod:`contract.errors`).
"""
