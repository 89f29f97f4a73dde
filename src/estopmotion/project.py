"""The character project file ``character.toml``: read, validate, resolve paths, write a new one.

A project names the template scan, the key-pose scans in animation order with one landmark
file per pose (template to pose), options per stage and export settings::

    [character]
    name = "blub"
    template = "template.obj"          # paths are relative to this file
    [[poses]]
    scan = "pose_0.obj"
    landmarks = "template_to_pose_0.landmarks.json"
    scan_parts = "pose_0.parts.json"   # optional, init "parts" with a parts file: the scan's parts
    [clean]        # optional: clean template and scans first (CleanOptions fields)
    [deform]       # options of the virtual-clay stage, used when [register] init = "deform"
    [register]     # NricpOptions fields, plus init = "rigid" | "deform" | "parts" | "auto",
                   # parts = "P.json" | "auto" and landmarks = "given" | "carry"
    [interpolate]  # method = "arap" | "linear", frames, easing, align, keep_volume
    [export]       # fps, hold, smooth, formats, preview
    [analyse]      # enabled, parts, grid: thesis 2.2's character analysis (report.html section)

:func:`load_project` checks the file's structure (unknown sections and keys, value types,
option values through each stage's own options class) and resolves paths; it reads no mesh.
:func:`estopmotion.pipeline.prepare` then reads and checks every input before any work.
Every problem is a :class:`ProjectError` naming the file and the key.
"""
from __future__ import annotations

import dataclasses
import importlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from . import inits as _inits
from .animation import ExportSettings
from .errors import EStopMotionError, OptionError, ProjectError
from .export import format_names

PROJECT_FORMAT = "estopmotion.character/1"

ALIGN_MODES = ("rigid", "similarity", "none")


def __getattr__(name: str):
    # read from the tables when asked, so that an entry added at run time is allowed too
    if name == "REGISTER_INITS":  # the names of estopmotion.inits.INITS
        return _inits.names()
    if name == "EXPORT_FORMATS":  # the names of kind "format" in estopmotion.export.WRITERS
        return format_names()
    raise AttributeError(name)


# keys of the pipeline itself (the rest of a stage table goes to that stage's options class)
_CHARACTER_KEYS = {"name", "template", "format"}
_POSE_KEYS = {"scan", "landmarks", "name", "scan_parts"}
_CLEAN_OWN = {"template", "scans"}
_REGISTER_OWN = {"init", "parts", "landmarks"}
# [register] landmarks: "given" (every pose has its file) or "carry" (poses without one get pairs
# carried from the neighbouring pose's registration: estopmotion.pipeline.carry)
LANDMARK_MODES = ("given", "carry")
_INTERP_KEYS = {"method", "frames", "easing", "align", "keep_volume"}
_EXPORT_KEYS = {"fps", "hold", "smooth", "formats", "preview", "turntable"}
_ANALYSE_KEYS = {"enabled", "parts", "grid"}
_SECTIONS = {"character", "poses", "clean", "deform", "register", "interpolate", "export", "analyse"}

# where each stage's options class lives: section -> (module, class)
STAGE_OPTIONS = {
    "clean": ("estopmotion.cleanup", "CleanOptions"),
    "deform": ("estopmotion.deform", "DeformOptions"),
    "register": ("estopmotion.register", "NricpOptions"),
}


@dataclass(frozen=True)
class PoseEntry:
    """One key pose: its scan, the template-to-pose landmark file (or None), a display name."""

    scan: Path
    landmarks: Path | None
    name: str
    scan_parts: Path | None = None  # init parts: the scan's parts file, named like the template's (register --scan-parts)


@dataclass(frozen=True)
class InterpolateSettings:
    method: str = "arap"
    frames: int = 6  # in-betweens between consecutive key poses
    easing: str = "linear"
    # express every registered pose in the first pose's frame: "rigid" keeps each pose's size
    # (clay keeps its volume; a similarity fit would shrink a squashed pose), "similarity"
    # also removes a scale difference between scans, "none" keeps each scan's placement
    align: str = "rigid"
    # every in-between's enclosed volume on the line between its keys' (clay keeps its volume;
    # ARAP alone drifts up to 0.6-0.8 % on a 150 degree twist): interpolate_sequence(keep_volume)
    keep_volume: bool = True


@dataclass(frozen=True)
class AnalyseSettings:
    """``[analyse]``: the character analysis stage (thesis 2.2; :mod:`estopmotion.pipeline.analyse`).

    ``enabled``: ``None`` (default) runs it and turns a failure into a warning (it costs
    ~0.4 s on the demo: docs/benchmarks.md), ``True`` runs it and fails the run on a
    problem, ``False`` leaves it out; ``parts``: a parts file (``estopmotion.parts/1``) of the template, else
    the whole character is one part; ``grid``: cells along the longest side for per-part
    volumes and overlaps (recommended 48).
    """

    enabled: bool | None = None
    parts: Path | None = None
    grid: int = 48


@dataclass(frozen=True)
class Project:
    """A validated ``character.toml`` with absolute paths; stage tables are plain dicts."""

    path: Path
    name: str
    template: Path
    poses: tuple[PoseEntry, ...]
    clean: dict | None = None  # None: no cleanup stage
    clean_template: bool = True
    clean_scans: bool = True
    deform: dict = field(default_factory=dict)
    register: dict = field(default_factory=dict)
    register_init: str = "rigid"
    register_parts: Path | str | None = None  # [register] parts: the template's parts file or "auto" (init parts)
    register_landmarks: str = "given"
    interpolate: InterpolateSettings = InterpolateSettings()
    export: ExportSettings = ExportSettings()
    analyse: AnalyseSettings = AnalyseSettings()

    @property
    def directory(self) -> Path:
        return self.path.parent

    def input_files(self) -> list[Path]:
        """Every file the project reads (template, scans, landmark files)."""
        files = [self.template]
        for p in self.poses:
            files.append(p.scan)
            if p.landmarks is not None:
                files.append(p.landmarks)
            if p.scan_parts is not None:
                files.append(p.scan_parts)
        if isinstance(self.register_parts, Path):
            files.append(self.register_parts)
        if self.analyse.enabled is not False and self.analyse.parts is not None:
            files.append(self.analyse.parts)
        return files


# ----------------------------------------------------------------------------------------
# reading


def _err(path: Path, problem: str) -> ProjectError:
    return ProjectError(problem, str(path))


def _check_keys(path: Path, where: str, table: dict, allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _err(path, f"unknown key '{unknown[0]}' in {where} (allowed: {', '.join(sorted(allowed))})")


def _str(path, where, key, value) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _err(path, f"{where} {key} must be a non-empty string, got {value!r}")
    return value


def _bool(path, where, key, value) -> bool:
    if not isinstance(value, bool):
        raise _err(path, f"{where} {key} must be true or false, got {value!r}")
    return value


def _choice(path, where, key, value, choices) -> str:
    if value not in choices:
        raise _err(path, f"{where} {key} = {value!r} is not one of {', '.join(map(repr, choices))}")
    return value


def _resolve(base: Path, rel: str) -> Path:
    p = Path(rel).expanduser()
    return (p if p.is_absolute() else base / p).resolve()


def load_project(path: str | Path, *, check_options: bool = True) -> Project:
    """Read and validate ``character.toml``; raise :class:`ProjectError` naming file and key.

    Checks: the TOML parses; only known sections and keys; a template and at least one pose;
    value types and choices; every stage table accepted by that stage's options class (when
    the stage is installed and ``check_options``).  Paths are resolved against the file's
    folder but not opened here (see :func:`estopmotion.pipeline.prepare`).
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise _err(path, "project file not found")
    if path.is_dir():
        cand = path / "character.toml"
        if not cand.exists():
            raise _err(path, "is a directory without a character.toml")
        path = cand
    path = path.resolve()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM (Windows editors) is not TOML
    except tomllib.TOMLDecodeError as exc:
        raise _err(path, f"not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _err(path, f"cannot read: {exc}") from None
    base = path.parent
    unknown = sorted(set(data) - _SECTIONS)
    if unknown:
        raise _err(path, f"unknown section [{unknown[0]}] (known: {', '.join(sorted(_SECTIONS))})")
    for sec in _SECTIONS - {"poses"}:
        if sec in data and not isinstance(data[sec], dict):
            raise _err(path, f"[{sec}] must be a table")

    char = data.get("character")
    if char is None:
        raise _err(path, "missing [character] section with the template scan")
    _check_keys(path, "[character]", char, _CHARACTER_KEYS)
    if "template" not in char:
        raise _err(path, "[character] template is missing (the scan every pose is registered from)")
    template = _resolve(base, _str(path, "[character]", "template", char["template"]))
    name = _str(path, "[character]", "name", char.get("name", template.stem))

    poses_raw = data.get("poses")
    if not poses_raw:
        raise _err(path, "no key poses: add one [[poses]] table per key pose with scan = \"...\"")
    if not isinstance(poses_raw, list) or not all(isinstance(p, dict) for p in poses_raw):
        raise _err(path, "poses must be an array of tables ([[poses]])")
    poses = []
    for i, p in enumerate(poses_raw):
        where = f"[[poses]] #{i + 1}"
        _check_keys(path, where, p, _POSE_KEYS)
        if "scan" not in p:
            raise _err(path, f"{where} has no scan")
        scan = _resolve(base, _str(path, where, "scan", p["scan"]))
        lm = _resolve(base, _str(path, where, "landmarks", p["landmarks"])) if "landmarks" in p else None
        pname = _str(path, where, "name", p.get("name", scan.stem))
        sp = _resolve(base, _str(path, where, "scan_parts", p["scan_parts"])) if "scan_parts" in p else None
        poses.append(PoseEntry(scan=scan, landmarks=lm, name=pname, scan_parts=sp))
    names = [p.name for p in poses]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(path, f"two poses are named '{dup[0]}': give each [[poses]] a distinct name")

    clean = None
    clean_template = clean_scans = True
    if "clean" in data:
        clean = dict(data["clean"])
        clean_template = _bool(path, "[clean]", "template", clean.pop("template", True))
        clean_scans = _bool(path, "[clean]", "scans", clean.pop("scans", True))

    register = dict(data.get("register", {}))
    register_init = _choice(path, "[register]", "init", register.pop("init", "rigid"), _inits.names())
    register_parts = register.pop("parts", None)
    if register_parts is not None:
        register_parts = _str(path, "[register]", "parts", register_parts)
        if register_init != "parts":
            raise _err(path, "[register] parts is for init = \"parts\"")
        if register_parts != "auto":
            register_parts = _resolve(base, register_parts)
    with_scan_parts = [p.name for p in poses if p.scan_parts is not None]
    if with_scan_parts and not isinstance(register_parts, Path):
        raise _err(path, f"pose '{with_scan_parts[0]}' has scan_parts, which needs [register] init = \"parts\" and "
                         "parts = \"<the template's parts file>\" (the scan's parts are matched to it by name)")
    register_landmarks = _choice(path, "[register]", "landmarks", register.pop("landmarks", "given"), LANDMARK_MODES)
    deform = dict(data.get("deform", {}))

    it = data.get("interpolate", {})
    _check_keys(path, "[interpolate]", it, _INTERP_KEYS)
    interp = _interpolate_settings(path, it)

    ex = data.get("export", {})
    _check_keys(path, "[export]", ex, _EXPORT_KEYS)
    export = _export_settings(path, ex)

    analyse = _analyse_settings(path, base, data.get("analyse", {}))

    project = Project(
        path=path, name=name, template=template, poses=tuple(poses), clean=clean,
        clean_template=clean_template, clean_scans=clean_scans, deform=deform, register=register,
        register_init=register_init, register_parts=register_parts, register_landmarks=register_landmarks,
        interpolate=interp, export=export, analyse=analyse,
    )
    if check_options:
        stage_options(project)
    return project


def _interpolate_settings(path: Path, it: dict) -> InterpolateSettings:
    from .interpolate import EASINGS, METHODS

    methods, easings = METHODS, EASINGS
    d = InterpolateSettings()
    frames = it.get("frames", d.frames)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
        raise _err(path, f"[interpolate] frames must be a whole number >= 0 (in-betweens per pair), got {frames!r}")
    return InterpolateSettings(
        method=_choice(path, "[interpolate]", "method", it.get("method", d.method), methods),
        frames=frames,
        easing=_choice(path, "[interpolate]", "easing", it.get("easing", d.easing), easings),
        align=_choice(path, "[interpolate]", "align", it.get("align", d.align), ALIGN_MODES),
        keep_volume=_bool(path, "[interpolate]", "keep_volume", it.get("keep_volume", d.keep_volume)),
    )


def _analyse_settings(path: Path, base: Path, an: dict) -> AnalyseSettings:
    _check_keys(path, "[analyse]", an, _ANALYSE_KEYS)
    d = AnalyseSettings()
    grid = an.get("grid", d.grid)
    if isinstance(grid, bool) or not isinstance(grid, int) or not 4 <= grid <= 256:
        raise _err(path, f"[analyse] grid must be a whole number in 4..256 (cells along the longest side), got {grid!r}")
    parts = an.get("parts")
    enabled = an.get("enabled")
    return AnalyseSettings(enabled=None if enabled is None else _bool(path, "[analyse]", "enabled", enabled),
                           parts=None if parts is None else _resolve(base, _str(path, "[analyse]", "parts", parts)),
                           grid=grid)


def _export_settings(path: Path, ex: dict) -> ExportSettings:
    d = ExportSettings()
    fps = ex.get("fps", d.fps)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0 or fps > 1000:
        raise _err(path, f"[export] fps must be a number in (0, 1000], got {fps!r}")
    hold = ex.get("hold", d.hold)
    if isinstance(hold, bool) or not isinstance(hold, int) or hold < 1:
        raise _err(path, f"[export] hold must be a whole number >= 1 (1 = on ones, 2 = on twos), got {hold!r}")
    formats = ex.get("formats", list(d.formats))
    if isinstance(formats, str):
        formats = [formats]
    if not isinstance(formats, list) or not formats:
        raise _err(path, f"[export] formats must be a non-empty list from {list(format_names())}, got {formats!r}")
    for f in formats:
        _choice(path, "[export]", "formats entry", f, format_names())
    return ExportSettings(
        fps=float(fps), hold=hold, smooth=_bool(path, "[export]", "smooth", ex.get("smooth", d.smooth)),
        formats=tuple(dict.fromkeys(formats)),
        preview=_bool(path, "[export]", "preview", ex.get("preview", d.preview)),
        turntable=_bool(path, "[export]", "turntable", ex.get("turntable", d.turntable)),
    )


def _options_class(section: str):
    mod_name, cls_name = STAGE_OPTIONS[section]
    try:
        mod = importlib.import_module(mod_name)
    except ImportError:
        return None
    return getattr(mod, cls_name, None)


def build_options(project_path: Path, section: str, table: dict | None):
    """The stage's options object from its table (None when the stage is not installed).

    Unknown keys and invalid values become a :class:`ProjectError` naming ``[section] key``.
    """
    cls = _options_class(section)
    if cls is None or table is None:
        return None
    names = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else None
    own = {"clean": _CLEAN_OWN, "register": _REGISTER_OWN}.get(section, set())
    if names is not None:
        _check_keys(project_path, f"[{section}]", table, names | own)
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items() if k not in own}
    try:
        opts = cls(**kwargs)
        if hasattr(opts, "validate"):
            opts.validate()
    except EStopMotionError as exc:
        raise _err(project_path, f"[{section}] {exc.problem}") from None
    except (TypeError, ValueError) as exc:
        raise _err(project_path, f"[{section}] {exc}") from None
    return opts


def stage_options(project: Project) -> dict:
    """Options objects per stage section (``clean``, ``deform``, ``register``), validated.

    A section is built when its table is given or the project's registration init uses it
    (:attr:`estopmotion.inits.Init.sections`).
    """
    out = {}
    if project.clean is not None:
        out["clean"] = build_options(project.path, "clean", project.clean)
    used = _inits.get_init(project.register_init, str(project.path)).sections
    for section in ("deform", "register"):
        table = getattr(project, section)
        if table or section in used or section == "register":
            out[section] = build_options(project.path, section, table)
    if "parts" in used:  # init parts: its options come from [register] parts (a file is keyed by its content)
        import hashlib

        from .inits.parts import PartsOptions

        p = project.register_parts
        if isinstance(p, Path):
            if not p.is_file():
                raise _err(project.path, f"[register] parts file {str(p)!r} does not exist (make it with "
                                         "'estopmotion segment', or write parts = \"auto\")")
            out["parts"] = PartsOptions(parts=str(p), digest=hashlib.sha256(p.read_bytes()).hexdigest())
        else:
            out["parts"] = PartsOptions()
    return out


# ----------------------------------------------------------------------------------------
# writing a new project


def _rel(path: Path, base: Path) -> str:
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        import os

        try:
            return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()
        except ValueError:  # another drive on Windows
            return path.resolve().as_posix()


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def project_text(
    directory: Path,
    template: Path,
    poses: list[Path],
    landmarks: list[Path | None],
    name: str,
) -> str:
    """The commented ``character.toml`` text for :func:`write_project` (paths relative)."""
    L = [
        "# E-StopMotion character project.  Run:  estopmotion reconstruct character.toml --out out/",
        "# Paths are relative to this file.  Every section below [[poses]] is optional.",
        "",
        "[character]",
        f"name = {_toml_str(name)}",
        "# the clean scan whose connectivity (and UVs/texture) every frame of the animation shares",
        f"template = {_toml_str(_rel(template, directory))}",
        "",
        "# one [[poses]] per key pose, in animation order",
        "# landmarks: template_vertex -> pose pairs (estopmotion.landmarks/1 JSON); see docs/tutorial.md",
    ]
    for pose, lm in zip(poses, landmarks):
        L += ["[[poses]]", f"scan = {_toml_str(_rel(pose, directory))}"]
        if lm is not None:
            L.append(f"landmarks = {_toml_str(_rel(lm, directory))}")
        else:
            L.append(f"# landmarks = \"template_to_{pose.stem}.landmarks.json\"   # needed before reconstruct")
        L.append("")
    L += [
        "# [clean]                  # uncomment to repair scans first (holes, non-manifold, remesh)",
        "# template = true          # clean the template too (landmarks follow by nearest vertex)",
        "# scans = true",
        "",
        "[register]                 # non-rigid ICP of the template onto every pose (thesis 5.2)",
        "init = \"deform\"            # clay toward the landmarks first (thesis Alg. 3); \"rigid\": straight from the landmark alignment (faster); \"auto\": chosen per pose from a quick analysis",
        "# landmarks = 'carry'      # landmark files for one pose only: the others get pairs carried from their neighbour",
        "",
        "# [deform]                 # virtual clay options, used with init = \"deform\"",
        "",
        "[interpolate]",
        "method = \"arap\"            # \"arap\" (as-rigid-as-possible) or \"linear\"",
        "frames = 6                 # in-betweens between consecutive key poses",
        "easing = \"linear\"          # \"linear\" or \"ease\" (slow in, slow out)",
        "align = \"rigid\"            # move every pose onto the first: \"rigid\", \"similarity\" (scans of different scale), \"none\"",
        "",
        "[export]",
        "fps = 12                   # playback rate",
        "hold = 2                   # 1 = on ones, 2 = on twos",
        "smooth = false             # true: cross-fade between frames instead of stop-motion steps",
        "formats = [\"glb\", \"obj\", \"usd\"]",
        "preview = true             # contact sheet, playback GIF/MP4 and report.html",
        "",
        "# [analyse]                # character analysis in report.html (thesis 2.2), on by default",
        "# parts = \"parts.json\"     # estopmotion.parts/1 file of the template; default: one part",
        "# enabled = false",
        "",
    ]
    return "\n".join(L)


def _check_meshes(template: Path, poses: list[Path]) -> None:
    """``init`` loads what it is given: an empty, garbage, NaN or face-less mesh is a MeshError now,
    not at ``reconstruct``; the template must also be a closed 2-manifold (or be cleaned first)."""
    from .io import load_mesh
    from .validate import require

    t = load_mesh(template)
    for p in poses:
        load_mesh(p)
    try:
        require(t, closed=True)
    except EStopMotionError as exc:
        raise ProjectError(f"{exc.problem}; the template must be a closed 2-manifold: run 'estopmotion clean' on it "
                           "first, or uncomment [clean] in the written character.toml", str(template)) from None


def write_project(
    directory: str | Path,
    template: str | Path,
    poses: list[str | Path],
    *,
    landmarks: list[str | Path] | None = None,
    name: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``directory/character.toml`` (commented) for the given scans; returns its path.

    Landmark files default to ``template_to_<pose>.landmarks.json`` in the project folder or
    next to the scan when such a file exists; otherwise the key is written commented out.
    """
    from .fileio import write_text_atomic

    directory = Path(directory).expanduser()
    dest = directory / "character.toml"
    template = Path(template).expanduser()
    pose_paths = [Path(p).expanduser() for p in poses]
    if not pose_paths:
        raise OptionError("give at least one key pose scan (--poses P1 P2 ...)")
    for f in [template, *pose_paths]:
        if not f.is_file():
            raise ProjectError("scan not found", str(f))
    _check_meshes(template, pose_paths)
    if landmarks:
        if len(landmarks) != len(pose_paths):
            raise OptionError(f"{len(landmarks)} landmark files for {len(pose_paths)} poses: give one per pose")
        lms: list[Path | None] = [Path(x).expanduser() for x in landmarks]
        for f in lms:
            if not f.is_file():
                raise ProjectError("landmark file not found", str(f))
    else:
        lms = []
        for p in pose_paths:
            fname = f"template_to_{p.stem}.landmarks.json"
            found = [c for c in (directory / fname, p.parent / fname) if c.exists()]
            lms.append(found[0] if found else None)
    if dest.exists() and not overwrite:
        raise ProjectError("already exists (use --force to overwrite)", str(dest))
    text = project_text(directory, template, pose_paths, lms, name or template.stem)
    write_text_atomic(dest, text)
    return dest
