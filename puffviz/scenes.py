"""Scenes: everything a run needs (particles, release, flow, physics switches, stations, seed), as data.

A scene is a TOML file: one of those shipped in ``puffviz/data/scenes/`` (by name) or any file (by path). Loading
validates every field and raises :class:`SceneError` naming the file, the table and the field, with the allowed
range; a file that is not UTF-8 text or not TOML is refused the same way. Layout::

    [scene]      name, title, description, seed
    [[species]]  name, diameter (m), density (kg/m³), fraction (share of the particles; default equal shares)
    [release]    kind = "lattice" | "gas", count, ...   (see Release)
    [params]     any engine.Params field (SI), e.g. collisions = false
    [run]        until_y_over_m (lattice puffs) or duration (s)

The release of the paper's puffs (Avila & Rodriguez-Meza 2004, section 5), with the choices it leaves open fixed here
so that no one tunes them to a result: 12,800 particles at once on a 20 x 32 x 20 (x, y, z) lattice whose gap
between neighbours is ``gap`` diameters (centre spacing (1 + gap) d, d the largest diameter), centred at y/M =
``height_over_m`` (20); each particle starts at the mean flow minus its terminal settling velocity, with no lateral
velocity and no spin; the lateral period W is set so that the solids volume fraction N (pi/6) d³ / (W² H) equals
``volume_fraction`` (0.0089), with H the lattice's vertical extent. ``Scene.build()`` makes the
``engine.Simulation`` through ``Simulation.from_arrays``, the engine's one entrance.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np

from engine import Params, Simulation, terminal_velocity

from . import data


class SceneError(ValueError):
    """A scene file or override that is not valid; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Species:
    name: str
    diameter: float   # m
    density: float    # kg/m³
    fraction: float   # share of the particles


@dataclasses.dataclass(frozen=True)
class Release:
    """How the particles start.

    kind "lattice": count, shape (nx, ny, nz), gap (surface gap in diameters), height_over_m (y/M of the centre),
    volume_fraction (sets the lateral period). kind "gas": count, volume_fraction (sets a fully periodic cube),
    velocity_rms (m/s per component, Maxwellian, zero total momentum).
    """
    kind: str = "lattice"
    count: int = 12800
    shape: tuple = (20, 32, 20)
    gap: float = 1.0
    height_over_m: float = 20.0
    volume_fraction: float = 0.0089
    velocity_rms: float = 0.1


@dataclasses.dataclass(frozen=True)
class Scene:
    name: str
    title: str
    description: str
    species: tuple
    release: Release
    params: Params
    seed: int = 0
    until_y_over_m: float = 171.0
    duration: float | None = None
    source: str = ""

    # ------------------------------------------------------------------ variants
    def with_changes(self, particles=None, seed=None, volume_fraction=None, **params) -> "Scene":
        """A copy with another particle count, seed, release volume fraction or Params fields (validated like a
        scene file; a volume fraction whose lateral period would not hold the lattice is refused here, not at build).
        """
        scene = self
        if particles is not None:
            _check_int("particles", particles, 1, 10 ** 7, where="override")
            scene = dataclasses.replace(scene, release=dataclasses.replace(scene.release, count=int(particles)))
        if volume_fraction is not None:
            alpha = _num({"volume_fraction": volume_fraction}, "volume_fraction", "override [release]", lo=0.0,
                         lo_open=True, hi=0.5)
            scene = dataclasses.replace(scene, release=dataclasses.replace(scene.release, volume_fraction=alpha))
        if seed is not None:
            _check_int("seed", seed, 0, 2 ** 63 - 1, where="override")
            scene = dataclasses.replace(scene, seed=int(seed))
        if params:
            scene = dataclasses.replace(scene, params=_params(self.params, params, "override", dict(params)))
        _check_consistency(scene, "override")
        if volume_fraction is not None:
            _release_arrays(dataclasses.replace(scene, source="override"))  # SceneError if the period is too small
        return scene

    # ------------------------------------------------------------------ building
    @property
    def species_names(self) -> list:
        return [s.name for s in self.species]

    def initial_arrays(self) -> dict:
        """Release arrays (SI): positions, velocities (N, 3); diameters, densities, species (N,); and the periods."""
        return _release_arrays(self)

    def physical_params(self) -> Params:
        """The scene's Params with the periods its release sets."""
        arrays = self.initial_arrays()
        return self.params.replace(lateral_period=arrays["lateral_period"], vertical_period=arrays["vertical_period"])

    def build(self) -> Simulation:
        """A ready-to-run Simulation of this scene."""
        a = self.initial_arrays()
        params = self.params.replace(lateral_period=a["lateral_period"], vertical_period=a["vertical_period"])
        return Simulation.from_arrays(params, a["positions"], a["velocities"], a["diameters"], a["densities"],
                                      seed=self.seed, species=a["species"])

    def settling_velocities(self) -> np.ndarray:
        """Terminal settling speed of each species (m/s)."""
        return terminal_velocity(self.params, np.array([s.diameter for s in self.species]),
                                 np.array([s.density for s in self.species]))

    def end_time(self) -> float:
        """Time (s) by which the puff's mean height has passed until_y_over_m and the last R11 lag window is full."""
        if self.duration is not None:
            return self.duration
        counts = _species_counts(self)
        vt = self.settling_velocities()
        rise = self.params.mean_flow - float(np.sum(counts * vt) / np.sum(counts))
        distance = (self.until_y_over_m - self.release.height_over_m) * self.params.grid_mesh
        return distance / rise + self.params.lag_window


# ---------------------------------------------------------------------- loading
def list_scenes() -> list:
    """Names of the shipped scenes."""
    return data.names(data.SCENES)


def load_scene(name_or_path) -> Scene:
    """Load and validate a scene by name (a shipped scene) or by path (a .toml file)."""
    path = Path(name_or_path)
    if not path.suffix:
        item = data.resource(data.SCENES, f"{name_or_path}.toml")
        if not item.is_file():
            raise SceneError(f"unknown scene {str(name_or_path)!r}; known scenes: {', '.join(list_scenes())}")
        raw, source = item.read_bytes(), item.name
    else:
        if not path.exists():
            raise SceneError(f"scene file {str(path)!r} does not exist")
        try:
            raw, source = path.read_bytes(), path.name
        except OSError as err:
            raise SceneError(f"scene file {str(path)!r} cannot be read: {err.strerror or err}") from None
    return scene_from_dict(parse_toml(raw, source, SceneError), source=source)


def parse_toml(raw: bytes, source: str, error=ValueError) -> dict:
    """The TOML document in ``raw`` (bytes of a file named ``source``); ``error`` naming the file if the bytes are
    not UTF-8 text or not TOML."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{source}: not a text file: byte {raw[err.start]:#04x} at position {err.start} is not UTF-8 "
                    f"(a TOML file is UTF-8 text)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{source}: not valid TOML: {err}") from None


def scene_from_dict(data: dict, source: str = "<dict>") -> Scene:
    """Validate a parsed scene (the TOML layout above) and build the Scene."""
    check_keys(data, {"scene", "species", "release", "params", "run"}, source, "top level")
    head = data.get("scene", {})
    check_keys(head, {"name", "title", "description", "seed"}, source, "[scene]")
    name = _str(head, "name", source, "[scene]", default=Path(source).stem)
    seed = head.get("seed", 0)
    _check_int("seed", seed, 0, 2 ** 63 - 1, where=f"{source} [scene]")

    raw_species = data.get("species")
    if not isinstance(raw_species, list) or not raw_species:
        raise SceneError(f"{source}: [[species]] must list at least one particle species")
    params_table = data.get("params", {})
    if not isinstance(params_table, dict):
        raise SceneError(f"{source}: [params] must be a table")
    params = _params(Params(), params_table, source, params_table)
    species = []
    for k, sp in enumerate(raw_species):
        where = f"{source} [[species]] #{k + 1}"
        check_keys(sp, {"name", "diameter", "density", "fraction"}, source, where.split(" ", 1)[1])
        d = _num(sp, "diameter", where, lo=0.0, lo_open=True, hi=0.01, unit="m")
        rho = _num(sp, "density", where, lo=params.fluid_density, hi=1e5, unit="kg/m³",
                   lo_text=f"the fluid density {params.fluid_density}")
        frac = _num(sp, "fraction", where, lo=0.0, lo_open=True, hi=1.0, default=1.0 / len(raw_species))
        species.append(Species(_str(sp, "name", source, where, default=f"species {k + 1}"), d, rho, frac))
    total = sum(s.fraction for s in species)
    if abs(total - 1.0) > 1e-9:
        raise SceneError(f"{source} [[species]]: the fractions add up to {total:g}; they must add up to 1")

    rel = data.get("release", {})
    where = f"{source} [release]"
    check_keys(rel, {f.name for f in dataclasses.fields(Release)}, source, "[release]")
    kind = rel.get("kind", "lattice")
    if kind not in ("lattice", "gas"):
        raise SceneError(f"{where}: kind = {kind!r}: must be 'lattice' or 'gas'")
    count = rel.get("count", 12800)
    _check_int("count", count, 1, 10 ** 7, where=where)
    shape = rel.get("shape", [20, 32, 20])
    if (not isinstance(shape, list) or len(shape) != 3
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in shape)):
        raise SceneError(f"{where}: shape = {shape!r}: must be three integers >= 1 (nx, ny, nz)")
    release = Release(
        kind=kind, count=int(count), shape=tuple(shape),
        gap=_num(rel, "gap", where, lo=0.0, hi=100.0, default=1.0, unit="diameters"),
        height_over_m=_num(rel, "height_over_m", where, lo=params.decay_origin if params.turbulence_model ==
                           "decaying" else -1e9, lo_open=True, hi=1e4, default=20.0,
                           lo_text=f"the decay law's virtual origin y/M = {params.decay_origin:g}"),
        volume_fraction=_num(rel, "volume_fraction", where, lo=0.0, lo_open=True, hi=0.5, default=0.0089),
        velocity_rms=_num(rel, "velocity_rms", where, lo=0.0, hi=1e3, default=0.1, unit="m/s"),
    )
    run = data.get("run", {})
    check_keys(run, {"until_y_over_m", "duration"}, source, "[run]")
    until = _num(run, "until_y_over_m", f"{source} [run]", lo=release.height_over_m, lo_open=True, hi=1e4,
                 default=max(params.stations) if params.stations else 171.0,
                 lo_text=f"the release height y/M = {release.height_over_m:g}")
    duration = None
    if "duration" in run:
        duration = _num(run, "duration", f"{source} [run]", lo=0.0, lo_open=True, hi=1e4, unit="s")
    scene = Scene(name=name, title=_str(head, "title", source, "[scene]", default=name),
                  description=_str(head, "description", source, "[scene]", default=""),
                  species=tuple(species), release=release, params=params, seed=int(seed),
                  until_y_over_m=until, duration=duration, source=source)
    _check_consistency(scene, source)
    return scene


# ---------------------------------------------------------------------- validation helpers
def check_keys(table, allowed, source, where, error=None):
    """``table`` is a TOML table with only the keys ``allowed``; else ``error`` (default SceneError) naming the file
    ``source``, the table ``where`` and the unknown keys."""
    error = error or SceneError
    if not isinstance(table, dict):
        raise error(f"{source} {where}: must be a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error(f"{source} {where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _str(table, key, source, where, default):
    value = table.get(key, default)
    if not isinstance(value, str):
        raise SceneError(f"{source} {where}: {key} = {value!r}: must be a string")
    return value


def _num(table, key, where, lo=None, hi=None, lo_open=False, default=None, unit="", lo_text=None):
    if key not in table:
        if default is None:
            raise SceneError(f"{where}: {key} is missing")
        return float(default)
    value = table[key]
    u = f" {unit}" if unit else ""
    lo_s = lo_text or f"{lo:g}"
    allowed = f"a number {'>' if lo_open else '>='} {lo_s}{u}" + (f" and <= {hi:g}{u}" if hi is not None else "")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"{where}: {key} = {value!r}: must be {allowed}")
    value = float(value)
    if not math.isfinite(value):
        raise SceneError(f"{where}: {key} = {value!r}: must be finite ({allowed})")
    if lo is not None and (value <= lo if lo_open else value < lo) or hi is not None and value > hi:
        raise SceneError(f"{where}: {key} = {value!r}: must be {allowed}")
    return value


def _check_int(key, value, lo, hi, where):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise SceneError(f"{where}: {key} = {value!r}: must be an integer from {lo} to {hi}")


def _params(base: Params, changes: dict, source: str, raw: dict) -> Params:
    fields = {f.name for f in dataclasses.fields(Params)}
    unknown = sorted(set(changes) - fields)
    if unknown:
        raise SceneError(f"{source} [params]: unknown field(s) {unknown}; see engine.Params for the fields")
    for key, value in raw.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise SceneError(f"{source} [params]: {key} = {value!r}: must be finite")
    changes = {k: (tuple(v) if isinstance(v, list) else v) for k, v in changes.items()}
    try:
        return base.replace(**changes)
    except (ValueError, TypeError) as err:
        raise SceneError(f"{source} [params]: {err}") from None


def _check_consistency(scene: Scene, source):
    p = scene.params
    if scene.release.kind == "lattice":
        y0 = scene.release.height_over_m
        outside = [s for s in p.stations if not y0 < s <= scene.until_y_over_m]
        if outside and scene.duration is None:
            raise SceneError(f"{source} [params]: stations {outside} lie outside the run, which goes from the release "
                             f"at y/M = {y0:g} to y/M = {scene.until_y_over_m:g} ([run] until_y_over_m)")
    if scene.release.kind == "gas" and scene.duration is None:
        raise SceneError(f"{source} [run]: a gas release needs a duration (s)")
    spacing = (1.0 + scene.release.gap) * max(s.diameter for s in scene.species)
    if scene.release.kind == "lattice" and spacing < max(s.diameter for s in scene.species):
        raise SceneError(f"{source} [release]: gap must be >= 0")


# ---------------------------------------------------------------------- release geometry
def _species_counts(scene: Scene) -> np.ndarray:
    n = scene.release.count
    fractions = np.array([s.fraction for s in scene.species])
    counts = np.floor(fractions * n).astype(int)
    counts[np.argmax(fractions)] += n - counts.sum()
    return counts


def lattice_shape(shape, count):
    """The release lattice for ``count`` particles: ``shape`` scaled (same proportions) until it holds them all."""
    base = np.array(shape, float)
    scale = (count / base.prod()) ** (1.0 / 3.0)
    dims = np.maximum(1, np.round(base * scale)).astype(int)
    while dims.prod() < count:
        dims[np.argmin(dims / base)] += 1
    return tuple(int(d) for d in dims)


def _release_arrays(scene: Scene) -> dict:
    rel = scene.release
    n = rel.count
    counts = _species_counts(scene)
    labels = np.repeat(np.arange(len(scene.species)), counts)
    rng = np.random.default_rng(scene.seed)
    if len(scene.species) > 1:
        labels = rng.permutation(labels)
    diam = np.array([s.diameter for s in scene.species])[labels]
    dens = np.array([s.density for s in scene.species])[labels]
    d_max = float(diam.max())
    volume = float(np.sum(np.pi / 6.0 * diam ** 3))
    spacing = (1.0 + rel.gap) * d_max
    if rel.kind == "lattice":
        nx, ny, nz = lattice_shape(rel.shape, n)
        ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
        grid = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1).astype(float)
        grid = grid[np.lexsort((grid[:, 2], grid[:, 0], grid[:, 1]))][:n]  # fill from the bottom layer up
        pos = (grid - grid.mean(axis=0)) * spacing
        pos[:, 1] += rel.height_over_m * scene.params.grid_mesh
        height = ny * spacing
        lateral = math.sqrt(volume / (rel.volume_fraction * height))
        vel = np.zeros((n, 3))
        vt = scene.settling_velocities()[labels]
        vel[:, 1] = scene.params.mean_flow - vt
        if lateral < nx * spacing or lateral < nz * spacing:
            raise SceneError(f"{scene.source} [release]: volume_fraction = {rel.volume_fraction:g} makes the lateral "
                             f"period ({lateral:.3g} m) smaller than the lattice ({max(nx, nz) * spacing:.3g} m)")
        return dict(positions=pos, velocities=vel, diameters=diam, densities=dens, species=labels,
                    lateral_period=lateral, vertical_period=scene.params.vertical_period)
    # gas: a fully periodic cube, particles on a cubic lattice inside it, Maxwellian velocities
    side = (volume / rel.volume_fraction) ** (1.0 / 3.0)
    per_side = int(math.ceil(n ** (1.0 / 3.0)))
    if side / per_side < d_max * 1.0000001:
        raise SceneError(f"{scene.source} [release]: volume_fraction = {rel.volume_fraction:g} is too dense for a "
                         f"cubic start ({per_side}³ sites in a {side:.3g} m box)")
    ix, iy, iz = np.meshgrid(*(np.arange(per_side),) * 3, indexing="ij")
    grid = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1)[:n].astype(float)
    pos = (grid + 0.5) * (side / per_side)
    vel = rng.normal(0.0, rel.velocity_rms, (n, 3))
    vel -= (vel * (diam ** 3 * dens)[:, None]).sum(axis=0) / (diam ** 3 * dens).sum()
    return dict(positions=pos, velocities=vel, diameters=diam, densities=dens, species=labels,
                lateral_period=side, vertical_period=side)
