"""The recorder node: everything on ``{ns}/**`` into rerun, raw bytes and decoded views.

Subscribes ``{ns}/**`` once (so all keys arrive in one order), fetches the latched keys'
last samples at start, and hands each sample to
:class:`nodes.recording.session.SessionRecorder`; two workers write the raw form and
the views. Sinks (config): a ``.rrd`` file, written as ``FILE.rrd.part`` and moved into
place when the recorder stops, and/or a live viewer (``serve``: a gRPC server the viewer
connects to with ``rerun --connect``; ``spawn``: start a local viewer; ``auto``: spawn
when there is a display, else serve). The blueprint of :mod:`nodes.recording.blueprint`
is the recording's default, so ``rerun FILE.rrd`` opens into it. At shutdown the
per-key counts are printed, logged and stored in the recording (``recorder/stats``).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import rerun as rr
import zenoh

from nodes.recording import archive
from nodes.recording.blueprint import blueprint
from nodes.recording.session import SessionRecorder
from nodes.recording.views import ViewConfig, Views
from nodes.runtime import keys
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node


@dataclass(frozen=True)
class RecorderNodeConfig(ViewConfig):
    """Settings of the recorder (``nodes.recorder``): the views' (:class:`ViewConfig`) and

    Attributes:
        rrd_path: the ``.rrd`` to write (None: none).
        viewer: ``none``, ``serve``, ``spawn`` or ``auto`` (see the module notes).
        grpc_port: the viewer's gRPC port (serve / spawn); 0: a free one (serve).
        server_memory_limit: what a served viewer stream buffers for late viewers.
        flush_period_s: wall time between writes of the queued messages.
        max_pending_mib: queued payload beyond which messages are dropped (counted).
        stats_period_s: log the counts this often (wall s; 0: only at shutdown).
        view_centre_xy: where the map view looks from above (map frame, m); None: the dock.
    """

    rrd_path: str | None = "out/recording.rrd"
    viewer: Literal["none", "serve", "spawn", "auto"] = "none"
    grpc_port: int = 9876
    server_memory_limit: str = "25%"
    flush_period_s: float = 0.05
    max_pending_mib: float = 512.0
    stats_period_s: float = 60.0
    view_centre_xy: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rrd_path is None and self.viewer == "none":
            raise ValueError("the recorder needs rrd_path or a viewer")
        if not (self.flush_period_s > 0 and self.max_pending_mib > 0):
            raise ValueError("flush_period_s and max_pending_mib must be positive")


class RecorderNode(Node):
    def __init__(self, stack: StackConfig, cfg: RecorderNodeConfig, name: str = "recorder") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        timeline = archive.SIM_TIME if stack.use_sim_time else archive.ROBOT_TIME
        self.rec = archive.new_recording()
        centre = cfg.view_centre_xy or self.robot.dock.pose[:2]
        self._open_sinks(blueprint(timeline, (float(centre[0]), float(centre[1]))))
        views = Views(self.ns, self.robot.laser.mount, cfg)
        self.core = SessionRecorder(self.rec, self.ns, timeline, views, log=self.log,
                                    max_pending_bytes=int(cfg.max_pending_mib * 2**20))
        self._declared.append(self.session.declare_subscriber(f"{self.ns}/**", self._on_sample))
        self.reads[f"{self.ns}/**"] = "*"
        self.spawn(lambda: self._work(self.core.step), "raw")
        self.spawn(lambda: self._work(self.core.step_maps), "maps")
        self.spawn(self._fetch_latched, "latched")
        if cfg.stats_period_s > 0:
            self.every(cfg.stats_period_s, lambda: self.log.info(
                "recorded so far:\n%s", self.core.summary()), "stats")

    def _open_sinks(self, bp: Any) -> None:
        sinks: list[Any] = []
        cfg = self.cfg
        if cfg.rrd_path:
            Path(cfg.rrd_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(archive.partial_path(cfg.rrd_path)))
        viewer = cfg.viewer
        if viewer == "auto":
            viewer = "spawn" if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") else "serve"
        if viewer == "serve":
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=cfg.grpc_port,
                                           server_memory_limit=cfg.server_memory_limit))
            self.log.info("viewer stream on rerun+http://127.0.0.1:%d/proxy "
                          "(rerun --connect rerun+http://127.0.0.1:%d/proxy)", cfg.grpc_port, cfg.grpc_port)
        elif viewer == "spawn":
            rr.spawn(port=cfg.grpc_port, connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"))
        self.rec.set_sinks(*sinks, default_blueprint=bp)

    def stats(self) -> dict[str, Any]:
        """The node's counters and, under ``keys``, the messages received, recorded and
        dropped per key so far: a publisher can wait on them before it stops the
        recorder, rather than on a guess of the transport's delay."""
        out = super().stats()
        out["keys"] = self.core.stats()
        return out

    def _on_sample(self, sample: Any) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        self.core.submit(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(), time.time())

    def _fetch_latched(self) -> None:
        # Late joiners query a latched key for its last sample; services are not asked.
        for topic in keys.TOPICS:
            try:
                for reply in self.session.get(topic.key(self.ns), timeout=2.0):
                    if reply.ok is not None:
                        self._on_sample(reply.ok)
            except Exception as exc:
                self.drops.drop("latched_fetch", f"{topic.key(self.ns)}: {exc!r}")

    def _work(self, step: Any) -> None:
        while not self._stop.wait(self.cfg.flush_period_s):
            try:
                step()
            except Exception as exc:
                self.drops.drop("handler_error", f"recorder: {exc!r}")
                self.log.exception("recorder step failed")

    def close(self) -> None:
        super().close()  # stops the workers and the session: nothing more arrives
        self.core.step()
        self.core.step_maps()
        summary = self.core.summary()
        self.core.log_summary()
        if self.cfg.rrd_path:
            archive.finish(self.rec, self.cfg.rrd_path)
            summary += f"\nwrote {self.cfg.rrd_path} ({os.path.getsize(self.cfg.rrd_path) / 2**20:.1f} MiB)"
        else:
            self.rec.flush()
            self.rec.disconnect()
        stats = self.core.stats().values()
        self.log.info("recorder stopped: %d messages recorded, %d dropped",
                      sum(c["recorded"] for c in stats), sum(c["dropped"] for c in stats))
        print(summary, flush=True)


def run(stack: StackConfig, name: str = "recorder") -> None:
    cfg = stack.node_config(name, RecorderNodeConfig)
    RecorderNode(stack, cfg, name).spin()
