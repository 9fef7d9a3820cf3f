"""The operator's live view: a Foxglove WebSocket server (foxglove-sdk).

Stage: output (a sink of the slice thread).  Thread ownership: fed by the slice
thread; the SDK's server runs on its own threads.

Open Foxglove, *Open connection* → ``ws://127.0.0.1:8765``, and load
``deploy/foxglove/ergorig-live.json`` (plots of torque, residual, cadence
and T_Eff).  The server binds 127.0.0.1 by default.

The stream is decimated to ``rate_hz`` (every k-th sample of the 1 kHz
signals; every cycle's cadence; the residual of each completed cycle at the
same decimation) and fed from the daemon's 100 ms slices, never from the
receive loop, so a slow or absent viewer cannot slow acquisition: the
server is Rust, logging is non-blocking, and nothing is sent when nobody
is connected.
"""

from __future__ import annotations

import logging
from typing import Any

import foxglove
import numpy as np
import orjson

from contract import streams as S
from contract.errors import ConfigError
from contract.streams import SCHEMAS

log = logging.getLogger(__name__)
LIVE_CHANNELS = tuple(s.ch for s in (S.CRANK_SAMPLE, S.CRANK_RESIDUAL,
                                     S.CRANK_CADENCE, S.LOAD_T_EFF, S.CONTROL_BRAKE, S.STATUS,
                                     S.EVENTS, S.MODEL_MISMATCH, S.MODEL_EVENTS))


class LiveView:
    def __init__(self, host: str, port: int, rate_hz: float, rig_id: str,
                 sample_rate_hz: float = 1000.0):
        self.every = max(1, round(sample_rate_hz / rate_hz))
        self._ctx = foxglove.Context()
        self._chan = {t: foxglove.Channel(
            t, message_encoding="json", context=self._ctx,
            schema=foxglove.Schema(name=t.strip("/").replace("/", "."), encoding="jsonschema",
                                   data=orjson.dumps(SCHEMAS[t]))) for t in LIVE_CHANNELS}
        try:
            self._server = foxglove.start_server(name=f"ergorig {rig_id}", host=host, port=port,
                                                 context=self._ctx)
        except Exception as e:
            raise ConfigError(f"live_view: cannot listen on {host}:{port}: {e}") from None
        self.port = self._server.port
        self.sent = 0

    def columns(self, channel: str, log_ns: np.ndarray, fields: dict[str, Any]) -> None:
        ch = self._chan.get(channel)
        if ch is None or len(log_ns) == 0 or not ch.has_sinks():
            return
        idx = np.asarray(fields["seq"])
        keep = np.flatnonzero(idx % self.every == 0) if channel != S.CRANK_CADENCE.ch \
            else np.arange(len(idx))
        cols = {k: np.asarray(v)[keep].tolist() if np.ndim(v) else [v] * len(keep)
                for k, v in fields.items()}
        lts = np.asarray(log_ns)[keep].tolist()
        for i, lt in enumerate(lts):
            ch.log(orjson.dumps({k: c[i] for k, c in cols.items()}), log_time=lt)
        self.sent += len(lts)

    def event(self, channel: str, log_ns: int, obj: dict[str, Any]) -> None:
        ch = self._chan.get(channel)
        if ch is not None and ch.has_sinks():
            ch.log(orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY), log_time=log_ns)

    def close(self) -> None:
        try:
            self._server.stop()
        finally:
            for ch in self._chan.values():
                ch.close()
