"""The rerun recording of a run: grain positions, silo geometry, base-plate force and the M_a(M_t) curve.

Contract: ``Recorder(path, scene, model, every_s, connect=None)`` is a FillRun observer.  It logs the silo
(tube and base) once as static entities, the scene text as a static text document, grain radii and colours
whenever the grain count changes, positions every ``every_s`` of simulated time, scalars (base force, wall
force, kinetic energy, grain count) at the same frames, and each fill level on its own timeline
``fill_mass_g`` so that the viewer plots M_a against M_t.  ``on_end`` flushes and closes the file, whatever
stopped the run, so an interrupted run's recording opens.  rerun is imported lazily: nothing here runs unless
a recording is asked for.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .janssen import fit_janssen, janssen_mass

GRAIN_COLOUR = (205, 170, 90)
FRAMES_TARGET = 200


def default_record_every(scene) -> float:
    """Simulated seconds between frames so that a full run writes about FRAMES_TARGET frames."""
    est = estimate_sim_time(scene)
    return max(est / FRAMES_TARGET, scene.time.dt)


def estimate_sim_time(scene) -> float:
    f = scene.fill
    levels = math.ceil(scene.grain_count / f.batch_count)
    fall = math.sqrt(2 * max(f.pour_height, scene.d_max) / 9.81)
    return levels * (f.settle_min_time + 2 * fall + f.average_window)


class Recorder:
    def __init__(self, path: Path | None, scene, model, every_s: float, connect: str | None = None,
                 provenance: dict | None = None):
        import rerun as rr
        import rerun.blueprint as rrb
        self.rr = rr
        self.scene = scene
        self.model = model
        self.every_s = every_s
        self.path = Path(path) if path else None
        self.rec = rr.RecordingStream("taichi_silo", recording_id=None, send_properties=True)
        bp = self.blueprint(rrb)
        if self.path:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.path), default_blueprint=bp)
        if connect is not None:
            self.rec.connect_grpc(connect or None, default_blueprint=bp)
        self.next_frame = 0.0
        self.logged_count = -1
        self.provenance = provenance or {}
        self.closed = False

    @staticmethod
    def blueprint(rrb):
        return rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial3DView(origin="/silo", name="column"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/forces", name="base and wall force (N)"),
                rrb.TimeSeriesView(origin="/janssen", name="M_a against M_t (g)",
                                   time_ranges=None),
                rrb.TextDocumentView(origin="/scene", name="scene"),
            ), column_shares=[3, 2]))

    def _time(self, run):
        self.rec.set_time("sim_time", duration=run.sim_time)
        self.rec.set_time("step", sequence=run.step_count)

    def on_start(self, run):
        rr, rec = self.rr, self.rec
        s = self.scene
        r, h = 0.5 * s.silo.diameter, s.silo.height
        rec.log("silo/tube", rr.Cylinders3D(lengths=[h], radii=[r], centers=[[0, 0, 0.5 * h]],
                                            colors=[(120, 160, 220, 60)], fill_mode="MajorWireframe"),
                static=True)
        rec.log("silo/base", rr.Boxes3D(centers=[[0, 0, -0.001]], half_sizes=[[r * 1.2, r * 1.2, 0.001]],
                                        colors=[(90, 90, 90)]), static=True)
        rec.log("scene", rr.TextDocument(s.text, media_type="text/plain"), static=True)
        rec.log("provenance", rr.TextDocument(json.dumps(
            {k: v for k, v in self.provenance.items() if k != "scene_text"}, indent=1),
            media_type="text/plain"), static=True)

    def on_steps(self, run):
        if run.sim_time + 1e-12 >= self.next_frame:
            self.frame(run)
            self.next_frame = run.sim_time + self.every_s

    def frame(self, run):
        rr, rec = self.rr, self.rec
        n = run.n
        self._time(run)
        x = run.engine.positions(n).astype(np.float32)
        if n != self.logged_count:
            rec.log("silo/grains", rr.Points3D(x, radii=self.model.radius[:n].astype(np.float32),
                                               colors=[GRAIN_COLOUR]))
            self.logged_count = n
        else:
            rec.log("silo/grains", rr.Points3D.from_fields(positions=x))
        base, wall = run.engine.wall_forces(n)
        d = run.engine.diagnostics(n)
        rec.log("forces/base", rr.Scalars(base))
        rec.log("forces/wall", rr.Scalars(wall))
        rec.log("energy/kinetic", rr.Scalars(d["e_kin"]))
        rec.log("grains/count", rr.Scalars(float(n)))

    def on_level(self, run, level):
        rr, rec = self.rr, self.rec
        rec.set_time("fill_mass_g", sequence=int(round(level["m_t_kg"] * 1e3)))
        self._time(run)
        rec.log("janssen/M_a", rr.Scalars(level["m_a_kg"] * 1e3))
        rec.log("janssen/M_t", rr.Scalars(level["m_t_kg"] * 1e3))
        levels = run.result.levels
        if len(levels) >= 2:
            fit = fit_janssen([lv["m_t_kg"] for lv in levels], [lv["m_a_kg"] for lv in levels])
            rec.log("janssen/fit", rr.Scalars(float(janssen_mass(level["m_t_kg"], fit.m_sat)) * 1e3))
            rec.log("janssen/M_sat", rr.Scalars(fit.m_sat * 1e3))
        rec.log("levels/table", rr.AnyValues(**{k: [v] for k, v in level.items()}))

    def on_end(self, run, result):
        if self.closed:
            return
        try:
            self.frame(run)
            self.rec.log("status", rr_text(self.rr, f"{result.status}: {result.reason}"), static=True)
        finally:
            self.rec.flush()
            self.rec.disconnect()
            self.closed = True


def rr_text(rr, text: str):
    return rr.TextDocument(text, media_type="text/plain")
