"""Measuring points, recorded histories and the peak metrics: the public names of docs/metrics.md."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import beam
from .contact import SurfaceMap, point_probe
from .model import (  # noqa: F401  (bending_frequency, en1991_deck_frequency_limit: old import path)
    Bridge,
    HslmTrain,
    Model,
    RailCar,
    bending_frequency,
    en1991_deck_frequency_limit,
)
from .registry import (  # noqa: F401  (metric_label: old import path)
    SIDES,
    SLIDING_STEP,
    SLIDING_WINDOW,
    describe,
    metric_label,
    void_metric_name,
    void_seats,
)
from .structure import BeamLine, Structure, clean
from .vehicle import TrainModel

DECK_ACCELERATION_LIMIT = {"ballasted": 3.5, "direct_fastening": 5.0}  # m/s², EN 1990 Annex A2 (A2.4.4.2.1)


@dataclass
class Result:
    """Peaks (max |value| over each metric's window, solver/registry.py), time histories and metadata of one case."""

    peaks: dict[str, float]
    time: np.ndarray
    series: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def to_dict(self, series: bool = True) -> dict:
        out: dict = {"peaks": dict(self.peaks), "meta": dict(self.meta)}
        if series:
            out["time"] = self.time.tolist()
            out["series"] = {name: values.tolist() for name, values in self.series.items()}
        return out


def _probe_list(model: Model, structure: Structure):
    """Named measuring points: (name, dofs, coefs) of displacement along one direction."""
    probes = []
    for i, span in enumerate(structure.spans, start=1):
        mid = 0.5 * (span.x_start[0] + span.x_end)
        for plane, word in (("v", "vertical"), ("w", "lateral")):
            dofs, coefs = point_probe(structure, mid, None, plane)
            probes.append((f"bridge_{{q}}_{word}_span{i}", dofs[0], coefs[0]))
    if structure.rails:
        for point, x in model.output.points.items():
            for side in ("left", "right"):
                for plane, word in (("v", "vertical"), ("w", "lateral")):
                    dofs, coefs = point_probe(structure, x, side, plane)
                    probes.append((f"rail_{{q}}_{word}_{side}_{point}", dofs[0], coefs[0]))
    return probes


def _node_moment(span: BeamLine, node: int, bending_stiffness: float) -> tuple[np.ndarray, np.ndarray]:
    """DOFs and coefficients of the vertical bending moment M = EI·v'' at an interior node of a span: the mean of
    the curvatures of the two elements that meet there (each element's v'' is linear; at a node under a point load
    both are exact, in between their mean halves the error of the one carrying the load)."""
    parts = []
    for element, xi in ((node - 1, 1.0), (node, 0.0)):
        a, b = span.node_dofs[element], span.node_dofs[element + 1]
        dofs = np.array([a[beam.V], a[beam.DV], b[beam.V], b[beam.DV]])
        coefs = 0.5 * bending_stiffness * beam.hermite_curvature(np.array([xi]), span.length[element : element + 1])[0]
        parts.append(clean(dofs, coefs))
    return np.concatenate([d for d, _ in parts]), np.concatenate([c for _, c in parts])


def midspan_moment_probes(structure: Structure, bending_stiffness: float) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per span, the probes (DOFs, coefficients) of the vertical bending moment at mid-span, N·m per unit DOF: the
    mid-span node (an even number of elements), or the two nodes of the middle element (odd), or the single
    element's curvature at its middle (one element)."""
    out = []
    for span in structure.spans:
        if span.length.size == 1:
            a, b = span.node_dofs[0], span.node_dofs[1]
            dofs = np.array([a[beam.V], a[beam.DV], b[beam.V], b[beam.DV]])
            coefs = bending_stiffness * beam.hermite_curvature(np.array([0.5]), span.length[:1])[0]
            out.append([clean(dofs, coefs)])
            continue
        out.append([_node_moment(span, node, bending_stiffness) for node in _moment_nodes(span)])
    return out


def _moment_nodes(span: BeamLine) -> list[int]:
    """The node(s) nearest mid-span where the moment is read (none for a single element: its middle)."""
    n_el = span.length.size
    if n_el == 1:
        return []
    return [n_el // 2] if n_el % 2 == 0 else [n_el // 2, n_el // 2 + 1]


def moment_positions(structure: Structure) -> list[list[float]]:
    """x of the moment probes of midspan_moment_probes, per span, m."""
    return [[float(span.node_x[n]) for n in _moment_nodes(span)] or [0.5 * (span.x_start[0] + span.x_end)]
            for span in structure.spans]


@dataclass
class _VoidMetric:
    """How one void metric is computed from the recorded kinematics (void_seats in solver/registry.py)."""

    name: str
    probe: int  # column among the extra probes (kinematic vector b: displacement b·u, or a spring's elongation)
    kind: str  # "displacement", "acceleration" or "force"
    stiffness: float = 0.0  # force = −(k·e + c·ė), compression positive
    damping: float = 0.0
    contact: int = -1  # a gap support: force = −λ of this contact column instead
    scale: float = 1.0  # 1/area for pressures


def _void_metrics(model: Model, structure: Structure, wheels: int):
    """The void metrics and the extra probes (dofs, coefs) they read."""
    seats = void_seats(model)
    if not seats:
        return [], []
    track = model.track
    assert track is not None
    n_s = structure.sleeper_x.size
    spacing = track.sleeper_spacing
    gaps = structure.gap_supports
    gap_column = {(int(i), int(j)): wheels + c for c, (i, j) in enumerate(zip(gaps.sleeper, gaps.side, strict=True))}
    probes: list[tuple[np.ndarray, np.ndarray]] = []
    keys: dict[tuple, int] = {}

    def probe(key: tuple, dofs: np.ndarray, coefs: np.ndarray) -> int:
        if key not in keys:
            keys[key] = len(probes)
            probes.append((np.asarray(dofs), np.asarray(coefs, float)))
        return keys[key]

    def spring(group_name: str, row: int) -> tuple[int, float, float]:
        group = structure.springs[group_name]
        return (probe((group_name, row), group.dofs[row], group.coefs[row]), float(group.stiffness[row]),
                float(group.damping[row]))

    out = []
    layers = track.ballast
    for quantity, n, side, sleeper, suffix in seats:
        name = void_metric_name(quantity, n, side, suffix)
        i = int(round((sleeper * spacing - structure.sleeper_x[0]) / spacing))
        j = SIDES.index(side)
        row = j * n_s + i
        if quantity in ("sleeper_displacement", "sleeper_acceleration"):
            column = probe(("seat", i, j), [structure.sleeper_dofs[i, j]], [1.0])
            out.append(_VoidMetric(name, column, quantity.split("_")[1]))
            continue
        if quantity == "ballast_base_pressure":
            column, k, c = spring("foundation", row)
            out.append(_VoidMetric(name, column, "force", k, c, scale=1.0 / layers.ballast_base_area))
            continue
        group = "ballast" if quantity in ("sleeper_ballast_force", "ballast_pressure") else "rail_seat"
        column, k, c = spring(group, row)
        scale = 1.0 / layers.sleeper_bearing_area if quantity == "ballast_pressure" else 1.0
        out.append(_VoidMetric(name, column, "force", k, c, gap_column.get((i, j), -1), scale))
    return out, probes


class Recorder:
    """Collects the histories during the run and turns them into a Result."""

    def __init__(self, model: Model, structure: Structure, train: TrainModel, n_steps: int,
                 storage: np.ndarray | None = None):
        """`storage[d]`: where the state vectors hold structural DOF d (the DOF itself by default)."""
        self.model, self.train, self.structure = model, train, structure
        probes = _probe_list(model, structure)
        self.names = [name for name, _, _ in probes]
        self.wheels = getattr(train.contacts, "wheels", train.contacts.size)  # wheel contacts first, then gap supports
        self.gap_supports = structure.gap_supports
        self.void_metrics, extra = _void_metrics(model, structure, self.wheels)
        # Mid-span bending moments (columns after the void metrics' probes), per span.
        bridge = model.bridge
        moments = [] if bridge is None else midspan_moment_probes(
            structure, bridge.youngs_modulus * bridge.inertia_vertical)
        first = len(probes) + len(extra)
        self.moment_columns = []
        for span_probes in moments:
            self.moment_columns.append(list(range(first, first + len(span_probes))))
            first += len(span_probes)
            extra = extra + span_probes
        probes = probes + [(None, d, c) for d, c in extra]
        rows = np.repeat(np.arange(len(probes)), [len(d) for _, d, _ in probes])
        cols = np.concatenate([d for _, d, _ in probes]) if probes else np.zeros(0, int)
        vals = np.concatenate([c for _, _, c in probes]) if probes else np.zeros(0)
        P = sp.csr_matrix((vals, (rows, cols)), shape=(len(probes), structure.n))
        # Record only the few DOFs the probes read; interpolate after the run.
        self.probe_dofs = np.unique(cols).astype(int)
        self.P = P[:, self.probe_dofs].toarray()
        self.probe_index = self.probe_dofs if storage is None else storage[self.probe_dofs]
        n = n_steps + 1
        self.time = np.zeros(n)
        self.u_probe = np.zeros((n, self.probe_dofs.size))
        self.a_probe = np.zeros((n, self.probe_dofs.size))
        m = train.contacts.size
        self.lam = np.zeros((m, n))  # contact-major: the metrics read each contact's history as one row
        self.x: np.ndarray | None = None  # contact positions, set only by constructed records (see position)
        self.car_acc = np.zeros((n, train.cars, 2))
        self.sprung_acc = np.zeros((n, train.cars)) if train.car_dofs == 1 else None
        # Vehicle DOF numbers of every car body's (lateral, vertical) motion, (cars, 2).
        body = train.car_body_dofs
        self.car_body_index = None if body is None else (
            np.arange(train.cars)[:, None] * train.car_dofs + np.array(body)[None, :])
        # The same as arrays for the compiled kernel (empty when there is nothing to record).
        self.car_body_index_array = np.zeros((0, 2), np.int64) if body is None else self.car_body_index.astype(np.int64)
        self.sprung_acc_array = np.zeros((n, 0)) if self.sprung_acc is None else self.sprung_acc

    def position(self, contact: int) -> np.ndarray:
        """(steps + 1,) positions of one contact, m: computed from the times, one contact at a time (not recorded,
        and not kept for all contacts: 34 MB for a default run), or a row of `x` when a constructed record sets
        it ((m, steps + 1), contact-major like `lam`)."""
        return self.mean_position(np.array([contact]))

    def mean_position(self, contacts: np.ndarray) -> np.ndarray:
        """(steps + 1,) mean position of the given contacts, m (a car's: its centre)."""
        if getattr(self, "x", None) is not None:
            return self.x[contacts].mean(axis=0)
        lead = self.model.start_position() + self.model.train.speed * self.time
        return lead - float(np.mean(self.train.contacts.offset[contacts]))

    def record(self, step: int, t: float, state, inp, lam: np.ndarray) -> None:
        """`state` has the arrays u_s, a_s (structure) and a_v (vehicles) of this step."""
        self.time[step] = t
        self.u_probe[step] = state.u_s[self.probe_index]
        self.a_probe[step] = state.a_s[self.probe_index]
        if lam.size:
            self.lam[:, step] = lam
        if self.car_body_index is not None:
            self.car_acc[step] = state.a_v[self.car_body_index]
        if self.sprung_acc is not None:
            self.sprung_acc[step] = state.a_v

    def result(self, meta: dict) -> Result:
        model, train = self.model, self.train
        peaks: dict[str, float] = {}
        series: dict[str, np.ndarray] = {}
        keep = model.output.keep_series
        self.disp, self.acc = self.u_probe @ self.P.T, self.a_probe @ self.P.T
        n_public = len(self.names)
        rail_band = rail_acceleration_band(model)
        if rail_band is not None:
            meta["rail_acceleration_filter_hz"] = round(rail_band, 1)
        for j, template in enumerate(self.names):
            for quantity, data in (("displacement", self.disp[:, j]), ("acceleration", self.acc[:, j])):
                name = template.format(q=quantity)
                if rail_band is not None and quantity == "acceleration" and name.startswith("rail_"):
                    data = zero_phase_lowpass(data, model.time_step, rail_band)
                peaks[name] = float(np.max(np.abs(data)))
                if keep:
                    series[name] = data
        if model.bridge is not None:
            self._deck_metrics(peaks, series, meta, keep)
        c = train.contacts
        if hasattr(c, "wheel_contacts"):
            c = c.wheel_contacts()
        wheels = self.wheels
        if c.size and train.car_dofs > 1:
            self._wheel_metrics(peaks, series, keep, c, self.lam[:wheels])
        elif c.size:  # sprung masses: one bonded vertical contact each
            force = -self.lam[:wheels]
            peaks["contact_force_vertical"] = float(np.max(np.abs(force)))
            if keep:
                series["contact_force_vertical"] = force[0]
        self._lift_off_meta(meta, c, self.lam[:wheels])
        if train.car_body_dofs is not None:
            # While the car's centre is inside the section of interest (not the entry and exit kicks).
            lo, hi = section_of_interest(model)
            centre = np.stack([self.mean_position(np.flatnonzero(c.car == car)) for car in range(train.cars)], axis=1)
            inside = (centre >= lo) & (centre <= hi)
            for k, word in ((1, "vertical"), (0, "lateral")):
                peaks[f"car_body_acceleration_{word}"] = float(np.max(np.abs(self.car_acc[:, :, k]), where=inside,
                                                                       initial=0.0))
                if keep:
                    series[f"car_body_acceleration_{word}"] = self.car_acc[:, 0, k]
        if self.sprung_acc is not None:
            peaks["sprung_mass_acceleration"] = float(np.max(np.abs(self.sprung_acc)))
            if keep:
                series["sprung_mass_acceleration"] = self.sprung_acc[:, 0]
        if self.void_metrics:
            self._void_results(peaks, series, keep, self.disp[:, n_public:], self.acc[:, n_public:])
        if self.gap_supports.size:
            self._gap_meta(meta)
        apply_floors(peaks, train.static_wheel_load)
        return Result(peaks, self.time, series, meta)

    def _void_results(self, peaks: dict, series: dict, keep: bool, disp: np.ndarray, acc: np.ndarray) -> None:
        """Sleeper motion, support forces and pressures at and next to the voids. Elongation rates are rebuilt from
        the recorded accelerations with the integrator's own Newmark rule, v_{n+1} = v_n + Δt((1 − γ) a_n + γ a_{n+1})
        from rest at the static start, so the dashpot forces are the integrator's."""
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.0
        gamma = self.model.solver.gamma
        rate = np.zeros_like(disp)
        if disp.shape[0] > 1:
            rate[1:] = np.cumsum(dt * ((1.0 - gamma) * acc[:-1] + gamma * acc[1:]), axis=0)
        for metric in self.void_metrics:
            if metric.kind == "displacement":
                value = disp[:, metric.probe]
            elif metric.kind == "acceleration":
                value = acc[:, metric.probe]
            elif metric.contact >= 0:
                value = -self.lam[metric.contact] * metric.scale
            else:
                value = -(metric.stiffness * disp[:, metric.probe] + metric.damping * rate[:, metric.probe]) * metric.scale
            peaks[metric.name] = float(np.max(np.abs(value)))
            if keep:
                series[metric.name] = value

    def _lift_off_meta(self, meta: dict, c, lam: np.ndarray) -> None:
        """Lift-offs of the wheels, counted where the wheel is as it leaves the rail: `lift_off_events` inside the
        section of interest, `lift_off_events_outside_section` in the lead-in and lead-out (the entry and exit
        transients, no result). One count for both integrators, from the recorded forces: the contact law sets λ
        of an open contact to exactly 0 and a closed vertical contact always carries a compressive λ, so a lift-off
        is a step whose λ is 0 after a nonzero one."""
        lo, hi = section_of_interest(self.model)
        inside = outside = 0
        for j in np.flatnonzero((c.direction == 0) & ~c.bonded):
            closed = lam[j] != 0.0
            opened = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
            if opened.size:
                x = self.position(j)[opened]
                here = int(np.count_nonzero((x >= lo) & (x <= hi)))
                inside += here
                outside += opened.size - here
        meta["lift_off_events"] = inside
        meta["lift_off_events_outside_section"] = outside

    def _gap_meta(self, meta: dict) -> None:
        """Closures and openings of the gaps (a support's λ is nonzero exactly while it is closed)."""
        gaps = self.gap_supports
        closed = self.lam[self.wheels :] != 0.0  # (gaps, steps)
        closures = np.count_nonzero(~closed[:, :-1] & closed[:, 1:], axis=1)
        openings = np.count_nonzero(closed[:, :-1] & ~closed[:, 1:], axis=1)
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.0
        meta["gap_closures"] = int(closures.sum())
        meta["gap_openings"] = int(openings.sum())
        meta["gap_closures_per_seat"] = [
            {"void": int(gaps.void[c]) + 1, "side": SIDES[int(gaps.side[c])], "x": float(gaps.x[c]),
             "closures": int(closures[c]), "closed_time": float(np.count_nonzero(closed[c]) * dt)}
            for c in range(gaps.size)]

    def _deck_metrics(self, peaks: dict, series: dict, meta: dict, keep: bool) -> None:
        """EN 1991-2 deck acceleration per span (every frequency up to max(30 Hz, 1.5 f0, f3) passed with at least
        EN_PASSBAND_GAIN) and its EN 1990 utilisation."""
        bridge = self.model.bridge
        assert bridge is not None
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.0
        filters = []
        modes = []
        for i, length in enumerate(bridge.spans, start=1):
            raw = self.acc[:, self.names.index(f"bridge_{{q}}_vertical_span{i}")]
            f0, f3, f_max = bridge.en1991_band(length)
            applies = lowpass_applies(raw.size, dt, f_max, EN_PASSBAND_GAIN)
            filtered = zero_phase_lowpass(raw, dt, f_max, EN_PASSBAND_GAIN) if applies else raw
            name = f"bridge_deck_acceleration_en_span{i}"
            peaks[name] = float(np.max(np.abs(filtered)))
            if keep:
                series[name] = filtered
            filters.append({"span": i, "f0": f0, "f3": f3, "f_max": f_max})
            modes.append({"span": i, "modes": deck_band_modes(bridge, length, self.structure.rayleigh, applies)})
        for i, columns in enumerate(self.moment_columns, start=1):
            name = f"bridge_bending_moment_vertical_span{i}"
            values = self.disp[:, columns]
            # Two nodes (odd element count): at every instant the one with the larger |M|.
            moment = values[np.arange(values.shape[0]), np.argmax(np.abs(values), axis=1)]
            peaks[name] = float(np.max(np.abs(moment)))
            if keep:
                series[name] = moment
        limit = DECK_ACCELERATION_LIMIT[bridge.deck_type]
        worst = max(peaks[f"bridge_deck_acceleration_en_span{i}"] for i in range(1, len(bridge.spans) + 1))
        peaks["bridge_deck_acceleration_utilisation"] = worst / limit
        # φ'_dyn: the dynamic mid-span deflection over the static one of the same axle loads (EN 1991-2 6.4.6.5).
        static = static_midspan_deflections(self.model, self.structure, self.train)
        for i, value in enumerate(static, start=1):
            dynamic = peaks[f"bridge_displacement_vertical_span{i}"]
            peaks[f"bridge_dynamic_factor_span{i}"] = dynamic / value if value > 0 else 0.0
        # The same for the bending moment (the stress factor: σ = M·z/I), from the same quasi-static pass.
        static_moment = static_midspan_moments(self.model, self.structure, self.train)
        for i, value in enumerate(static_moment, start=1):
            dynamic = peaks[f"bridge_bending_moment_vertical_span{i}"]
            peaks[f"bridge_moment_dynamic_factor_span{i}"] = dynamic / value if value > 0 else 0.0
        meta["deck_type"] = bridge.deck_type
        meta["deck_acceleration_limit"] = limit
        meta["deck_acceleration_ok"] = bool(worst <= limit)
        meta["deck_acceleration_filter_hz"] = filters
        meta["deck_acceleration_modes"] = modes
        meta["bridge_static_deflection"] = static
        meta["bridge_static_moment"] = static_moment
        meta["damping_ratio"] = bridge.zeta
        meta["resonance_speeds"] = resonance_speeds(self.model, [f["f0"] for f in filters])

    def _wheel_metrics(self, peaks: dict, series: dict, keep: bool, c=None, lam: np.ndarray | None = None,
                       positions: np.ndarray | None = None) -> None:
        """Wheel forces and safety indices of the wheel contacts `c` (default: all of the train's) with their
        forces λ and positions (default: the recorded ones)."""
        model, train = self.model, self.train
        c = train.contacts if c is None else c
        # Contact-major (contacts, steps), like the recorder's arrays: each contact's history is one row, read in
        # place (selections and sign flips of the whole array took 0.25 s of a default run).
        # λ = −(force on the wheel); the force: vertical upward = wheel load P, lateral leftward = Q.
        lam = self.lam if lam is None else lam
        position = self.position if positions is None else positions.__getitem__
        P0 = train.static_wheel_load
        lo, hi = section_of_interest(model)
        half = model.output.force_window_half_width
        for side, word in ((0, "left"), (1, "right")):
            for d, dword in ((0, "vertical"), (1, "lateral")):
                rows = np.flatnonzero((c.side == side) & (c.direction == d))
                name = f"wheel_rail_force_{dword}_{word}"
                # The section of interest only: the entry and exit kicks in the lead-in/lead-out are not results.
                windows = {name: (lo, hi), **{f"{name}_{p}": (xp - half, xp + half)
                                              for p, xp in model.output.points.items()}}
                found = dict.fromkeys(windows, 0.0)
                for j in rows:
                    f, x = np.abs(lam[j]), position(j)
                    for key, (a, b) in windows.items():
                        found[key] = max(found[key], float(np.max(f, where=(x >= a) & (x <= b), initial=0.0)))
                peaks.update(found)
                if keep:
                    series[name] = -lam[rows[0]]
                    if model.output.per_wheel_forces:
                        for j in rows:
                            series[f"{name}_wheel{c.wheel[j] // 2 + 1}"] = -lam[j]
        # Safety indices as EN 14363 / UIC 518 evaluate (Y/Q)2m: 2 m sliding means along each wheel's travel.
        # The i-th lateral contact is the i-th vertical one's wheel (each lateral contact follows its wheel's).
        unloading, derailment = 0.0, 0.0
        for jv, jl in zip(np.flatnonzero(c.direction == 0), np.flatnonzero(c.direction != 0), strict=True):
            P, Q = np.maximum(-lam[jv], 0.0), -lam[jl]
            count, sum_p, sum_q = sliding_sums(position(jv), np.stack([P, Q], axis=1), lo, hi)
            has = count > 0
            if has.any():
                unloading = max(unloading, float(np.max((P0 - sum_p[has] / count[has]) / P0)))
            # No ratio while the wheel is off the rail: a window without wheel load has none.
            loaded = sum_p > LOAD_FLOOR * P0 * np.maximum(count, 1)
            if loaded.any():
                derailment = max(derailment, float(np.max(np.abs(sum_q[loaded]) / sum_p[loaded])))
        peaks["wheel_unloading_ratio"] = unloading
        peaks["derailment_coefficient"] = derailment


def static_axle_loads(model: Model, train: TrainModel) -> tuple[np.ndarray, np.ndarray]:
    """(distance behind the leading axle, m; static load, N) of every axle: the moving forces, or the train's
    weight shared equally by its axles (car27: the symmetric car's four axles; sprung masses: one contact each)."""
    if train.moving_loads.size:
        return train.moving_offsets, train.moving_loads
    offsets = np.array(model.axle_offsets())
    return offsets, np.full(offsets.size, train.weight / offsets.size)


STATIC_POSITIONS_PER_ELEMENT = 20  # train positions per (shortest) element of the quasi-static pass


def static_midspan_deflections(model: Model, structure: Structure, train: TrainModel) -> list[float]:
    """Largest static mid-span deflection of each span while the train's static axle loads pass, m (positive).

    The quasi-static run of φ'_dyn, without time stepping: by Maxwell–Betti the mid-span deflection under a unit
    load at x is the deflection at x under a unit load at mid-span, so one solve K g = p per span (p the
    mid-span probe) gives the whole influence line, read through the same surface interpolation as the moving
    loads (deck at ±e, or both rails over their pads). The train is then moved in steps of 1/20 of the shortest
    element; the influence line is a cubic within an element, so the sampled maximum is within ~1e-4 of the true
    one.
    """
    middles = [0.5 * (span.x_start[0] + span.x_end) for span in structure.spans]
    probes = [[point_probe(structure, x, None, "v")] for x in middles]
    return _static_maxima(model, structure, train, [[(d[0], c[0]) for d, c in span] for span in probes], middles)


def static_midspan_moments(model: Model, structure: Structure, train: TrainModel) -> list[float]:
    """Largest static mid-span bending moment of each span while the train's static axle loads pass, N·m (positive):
    the quasi-static reference of the moment (stress) φ'_dyn, read at the probes of bridge_bending_moment_vertical
    (midspan_moment_probes) and found as static_midspan_deflections finds the deflection (Maxwell–Betti: the
    moment at the probe under a unit load at x is the deflection at x under the probe's load vector)."""
    bridge = model.bridge
    if bridge is None:
        return []
    return _static_maxima(model, structure, train,
                          midspan_moment_probes(structure, bridge.youngs_modulus * bridge.inertia_vertical),
                          [x for span in moment_positions(structure) for x in span])


def _static_maxima(model: Model, structure: Structure, train: TrainModel,
                   probes: list[list[tuple[np.ndarray, np.ndarray]]], at: list[float]) -> list[float]:
    """Per span, the largest |b·u| over its probes b (DOFs, coefficients) and over every position of the train's
    static axle loads, from one influence line per probe (one sparse solve K g = b each). The train positions
    include those with an axle exactly over a probe position in `at` (m), where a moment's influence line has
    its kink."""
    if not structure.spans:
        return []
    flat = [probe for span in probes for probe in span]
    P = np.zeros((structure.n, len(flat)))
    for j, (dofs, coefs) in enumerate(flat):
        np.add.at(P[:, j], dofs, coefs)
    g = spla.splu(structure.K.tocsc()).solve(P)
    surface = SurfaceMap(structure, np.array([0, 1]))
    h = min(model.element_lengths()) / STATIC_POSITIONS_PER_ELEMENT
    x = np.arange(surface.x_start[0], surface.x_end + h, h)
    half = model.train.vehicle.contact_half_distance if isinstance(model.train.vehicle, RailCar) else 0.7465
    influence = np.zeros((x.size, len(flat)))
    for side, y in ((0, half), (1, -half)):  # each axle load split equally between its two wheels
        dofs, coefs = surface.vectors(x, np.full(x.size, side), np.zeros(x.size, int), np.full(x.size, y))
        influence -= 0.5 * np.einsum("xw,xwj->xj", coefs, g[dofs])  # the response to a downward unit load
    offsets, loads = static_axle_loads(model, train)
    leads = np.arange(x[0], x[-1] + offsets.max() + h, h)
    leads = np.union1d(leads, (np.asarray(at, float)[:, None] + offsets[None, :]).ravel())
    maxima = []
    for j in range(len(flat)):
        total = np.zeros(leads.size)
        for offset, load in zip(offsets, loads, strict=True):
            total += load * np.interp(leads - offset, x, influence[:, j], left=0.0, right=0.0)
        maxima.append(float(np.max(np.abs(total))))
    out, k = [], 0
    for span in probes:
        out.append(max(maxima[k : k + len(span)]))
        k += len(span)
    return out


RESONANCE_ORDERS = (1, 2, 3, 4)


def resonance_speeds(model: Model, first_frequencies: list[float]) -> list[dict]:
    """Speeds v_i = f0·D/i (i = 1..4) at which a regular axle-group spacing D excites the first bending mode of each
    span (EN 1991-2 6.4.6.2), m/s: D is the coach length of an HSLM-A train, or the car length of a train of two or
    more identical cars; none for a single car or sprung mass."""
    vehicle = model.train.vehicle
    if isinstance(vehicle, HslmTrain):
        spacing = vehicle.coach_length
    elif model.train.cars > 1:
        spacing = vehicle.length
    else:
        return []
    return [{"span": i, "f0": f0, "spacing": spacing, "orders": list(RESONANCE_ORDERS),
             "speeds": [f0 * spacing / k for k in RESONANCE_ORDERS]} for i, f0 in enumerate(first_frequencies, start=1)]


LOAD_FLOOR = 1e-9  # of the static wheel load: below it a force is round-off, not a force
ACCELERATION_FLOOR = 1e-6  # m/s² (1e-7 g, below any accelerometer's resolution)
RELATIVE_FLOOR = 1e-9  # displacements (of the case's largest displacement peak) and ratios (-)


def section_of_interest(model: Model) -> tuple[float, float]:
    """x range of the section of interest, m: 0..track.length, or the bridge when there is no track."""
    return (0.0, model.track.section_length) if model.track is not None else model.section()


def floors(peaks: dict[str, float], static_wheel_load: float) -> dict[str, float]:
    """SI unit -> the level below which a value of one case is round-off of an unexcited quantity, not a response
    (docs/metrics.md, 'Floor'); `peaks` are the case's own (its largest displacement sets the displacement floor)."""
    displacement_scale = max((v for n, v in peaks.items() if describe(n).unit == "m"), default=0.0)
    return {"N": LOAD_FLOOR * static_wheel_load, "m": RELATIVE_FLOOR * displacement_scale,
            "m/s²": ACCELERATION_FLOOR, "-": RELATIVE_FLOOR, "Pa": LOAD_FLOOR * static_wheel_load,  # Pa: per m²
            "N·m": LOAD_FLOOR * static_wheel_load}  # N·m: per m of lever arm


def apply_floors(peaks: dict[str, float], static_wheel_load: float) -> None:
    """Report peaks below a physically meaningless level (round-off of an unexcited quantity) as 0, in place."""
    units = {name: describe(name).unit for name in peaks}
    floor = floors(peaks, static_wheel_load)
    for name, value in peaks.items():
        if abs(value) < floor[units[name]]:
            peaks[name] = 0.0


FILTER_ORDER = 4  # Butterworth order of each pass; forward + backward gives order-8 roll-off and zero phase
HALF_POWER = 1.0 / np.sqrt(2.0)  # a filter's gain at its −3 dB point
# The EN deck acceleration's low-pass passes every frequency up to f_max with at least this gain: EN 1991-2
# 6.4.6.5(3) counts those modes in full, and a −3 dB point at f_max would take 29 % off a mode at f_max (a 32 m
# span's third mode). The −3 dB point then lies at 1.78·f_max (order 4, two passes).
EN_PASSBAND_GAIN = 0.99


# Rail accelerations count frequencies up to this multiple of the pinned-pinned frequency of the sleeper bay: the
# first pass band of the supported rail, a property of the continuous rail, so that refining the mesh does not move
# it. Above it a beam mesh has only its element modes, which a continuous rail does not have or which the time step
# does not resolve; their sampled peaks scatter by ±5 % from step to step (docs/model.md, 'Time step').
RAIL_BAND_FACTOR = 2.0


def rail_acceleration_band(model: Model) -> float | None:
    """Upper frequency of the rail accelerations, Hz (None without a track)."""
    if model.track is None:
        return None
    from .timestep import pinned_pinned_frequency

    return RAIL_BAND_FACTOR * pinned_pinned_frequency(model.track)


def deck_band_modes(bridge: Bridge, span: float, rayleigh: tuple[float, float], filtered: bool = True) -> list[dict]:
    """The bending modes of a span that the EN deck acceleration counts (f_n ≤ f_max, beam theory): per mode its
    order n, frequency (Hz), the Rayleigh damping ratio ζ_n = α/(2ω_n) + βω_n/2 the model gives it (-) and the
    gain of the deck acceleration's low-pass at f_n (-; 1 when the series was not filtered)."""
    alpha, beta = rayleigh
    f1, _, f_max = bridge.en1991_band(span)
    out = []
    for n in bridge.en1991_band_orders(span):
        frequency = n**2 * f1
        omega = 2 * np.pi * frequency
        out.append({"n": n, "frequency": frequency, "damping_ratio": alpha / (2 * omega) + beta * omega / 2,
                    "filter_gain": lowpass_gain(frequency, f_max, EN_PASSBAND_GAIN) if filtered else 1.0})
    return out


def lowpass_cutoff(f_max: float, gain: float = HALF_POWER, order: int = FILTER_ORDER) -> float:
    """Design cut-off fc of one Butterworth pass for which the two-pass gain at f_max is `gain`, Hz.

    Two passes square the magnitude, G(f) = |H|² = 1/(1 + (f/fc)^(2·order)); G(f_max) = gain puts fc at
    f_max·(1/gain − 1)^(−1/(2·order)): for gain 1/√2 (−3 dB) at f_max·(√2 − 1)^(−1/(2·order)).
    """
    return f_max * (1.0 / gain - 1.0) ** (-1.0 / (2 * order))


def lowpass_gain(frequency: float, f_max: float, gain: float = HALF_POWER, order: int = FILTER_ORDER) -> float:
    """Two-pass gain of zero_phase_lowpass(..., f_max, gain, order) at a frequency, -."""
    return 1.0 / (1.0 + (frequency / lowpass_cutoff(f_max, gain, order)) ** (2 * order))


def lowpass_applies(samples: int, dt: float, f_max: float, gain: float = HALF_POWER,
                    order: int = FILTER_ORDER) -> bool:
    """Whether zero_phase_lowpass filters a series of `samples` at step dt: its cut-off is below 0.9 × Nyquist and
    the series longer than the filter's padding."""
    return dt > 0 and lowpass_cutoff(f_max, gain, order) < 0.9 * 0.5 / dt and samples > 3 * (2 * order + 1)


def zero_phase_lowpass(signal: np.ndarray, dt: float, f_max: float, gain: float = HALF_POWER,
                       order: int = FILTER_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass (scipy.signal.sosfiltfilt) whose two-pass gain at f_max is `gain` (default
    −3 dB; the design cut-off is lowpass_cutoff). With the cut-off above 0.9 × Nyquist the step resolves nothing
    the filter would take out, and the signal is returned unchanged.

    The record's ends are padded by even reflection, not sosfiltfilt's default odd one: an odd extension mirrors the
    signal about its last sample, so a last sample on a large out-of-band excursion (the near-Nyquist element modes
    of a very fine rail mesh) becomes an offset that the low-pass passes, and the filtered record ended on that
    excursion (twice the in-band peak on 20 elements per bay). A reflection keeps the local mean.
    """
    if not lowpass_applies(signal.size, dt, f_max, gain, order):
        return np.array(signal, dtype=float)
    cutoff = lowpass_cutoff(f_max, gain, order)
    # Imported where a case filters its series, not with the solver: scipy.signal pulls in scipy.stats, about half of
    # the solver's import time (0.65 s), which the API, the CLI and a process about to start its first case need not
    # pay first (that case then pays it once, when it filters).
    from scipy.signal import butter, sosfiltfilt

    sos = butter(order, cutoff, btype="low", fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, signal, padtype="even")


def sliding_sums(x: np.ndarray, values: np.ndarray, lo: float, hi: float, length: float = SLIDING_WINDOW,
                 step: float = SLIDING_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample counts and column sums of `values` (n, 2) over windows [a, a + length] of the increasing positions x.

    Windows start at a = lo, lo + step, ... with a + length ≤ hi (one window [lo, hi] if the range is shorter):
    the 2 m sliding mean of EN 14363 / UIC 518 evaluated every 0.5 m of track. Returns (count, sum0, sum1).
    """
    span = hi - lo
    starts = lo + step * np.arange(int(np.floor((span - length) / step + 1e-9)) + 1) if span >= length else np.array([lo])
    ends = np.minimum(starts + length, hi)
    first = np.searchsorted(x, starts - 1e-9, side="left")
    last = np.searchsorted(x, ends + 1e-9, side="right")
    cumulative = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    sums = cumulative[last] - cumulative[first]
    return (last - first).astype(float), sums[:, 0], sums[:, 1]


def sliding_mean(x: np.ndarray, values: np.ndarray, lo: float, hi: float, length: float = SLIDING_WINDOW,
                 step: float = SLIDING_STEP) -> np.ndarray:
    """Mean of `values` over each sliding window of sliding_sums (NaN for a window without samples)."""
    count, total, _ = sliding_sums(x, np.stack([values, np.zeros_like(values)], axis=1), lo, hi, length, step)
    return np.divide(total, count, out=np.full(count.shape, np.nan), where=count > 0)
