"""Starting SUMO on a study's own files (docs/studies.md section 5).

SUMO reads the user's configuration, network and routes as they are; the tool adds only its own
options (:data:`TOOL_OPTIONS`): collision detection that keeps both vehicles, the run's tripinfo
and log in the run's folder, and the study's step and end. A study driven by one of SUMO's
models gets, besides, an additional file of copies of the vehicle types with that model, which
the chosen vehicles are switched to.
"""

from __future__ import annotations

import functools
import re
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from sumo_cavoid.scenario.model import SUMO_MODELS
from sumo_cavoid.scenario.study import DEFAULT_VTYPE, Study
from sumo_cavoid.sim import Backend, Simulation, connect_checked, sumo_binary
from sumo_cavoid.sim import protocol as tc

TRIPINFO_FILE = "tripinfo.xml"
LOG_FILE = "sumo.log"
SSM_FILE = "ssm.xml"
CONFIG_OUTPUTS_DIR = "sumo_outputs"  # the study config's own outputs (docs/studies.md section 5)
SSM_PET_THRESHOLD_S = 2.0  # SUMO's default: a merging or crossing conflict within 2 s
MODEL_TYPES_FILE = "model_types.add.xml"
# A study's controlled vehicles (docs/studies.md section 5) keep SUMO's safe speed (bit 1) with its
# right-of-way (8) and red-light (16) bits, so SUMO's own junction model holds them at red lights,
# yields and lane ends; the acceleration bounds (2, 4) are off, so a command is delivered exactly.
# Each one's car following ignores its lane leader (CF_IGNORE_IDS, renewed as leaders change):
# the leader is the controller's to handle, and a rear-end collision with it stays real.
SPEED_MODE_STUDY = 1 | 8 | 16
SPEED_MODE_SUMO = 31  # SUMO's default: every check on
CF_IGNORE_IDS = "carFollowModel.ignoreIDs"
TOOL_OPTIONS = (
    "--collision.action", "warn",  # keep both vehicles: the collision is counted, not hidden
    "--collision.mingap-factor", "0",  # physical contact only
    "--collision.check-junctions", "true",
    "--no-step-log", "true",
    "--output-prefix", "",  # a config's prefix would rename the tool's own files
)  # fmt: skip


def model_type_id(vtype: str, controller: str) -> str:
    """The copy of ``vtype`` driven by SUMO's model ``controller`` (``"sumo:ACC"``)."""
    return f"{vtype}@{controller.replace(':', '-')}"


def model_types_xml(study: Study, vtypes: list[str]) -> str:
    """Copies of the study's vehicle types with the controller's car-following model."""
    model = study.control.controller.split(":", 1)[1]
    lines = ["<additional>"]
    for vtype in vtypes:
        attrs = {k: v for k, v in study.vtype_attrs.get(vtype, {}).items()
                 if k not in ("id", "carFollowModel")}  # fmt: skip
        attrs = {"id": model_type_id(vtype, study.control.controller), "carFollowModel": model,
                 **attrs}  # fmt: skip
        text = " ".join(f"{k}={quoteattr(v)}" for k, v in attrs.items())
        lines.append(f"    <vType {text}/>")
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


def command(study: Study, work_dir: Path, extra_additional: Path | None = None) -> list[str]:
    """SUMO's command line for a study, writing its tripinfo and log into ``work_dir``."""
    if study.config_file is not None:
        cmd = [sumo_binary("sumo"), "-c", str(study.config_file)]
    else:
        cmd = [sumo_binary("sumo"), "-n", str(study.net_file),
               "-r", ",".join(str(p) for p in study.route_files)]  # fmt: skip
    adds = [str(p) for p in study.additional_files]
    if extra_additional is not None:
        adds.append(str(extra_additional))
    if adds:  # the config's own and the study's: on the command line it replaces the config's
        cmd += ["-a", ",".join(adds)]
    cmd += ["--step-length", f"{study.step_s:g}"]
    if study.end_s is not None:
        cmd += ["--end", f"{study.end_s:g}"]
    cmd += [*TOOL_OPTIONS, "--tripinfo-output", str(work_dir / TRIPINFO_FILE),
            "--log", str(work_dir / LOG_FILE)]  # fmt: skip
    if study.config_outputs:  # the config's own outputs: into the run's folder
        (work_dir / CONFIG_OUTPUTS_DIR).mkdir(exist_ok=True)
        for key, name in study.config_outputs:
            cmd += [f"--{key}", str(work_dir / CONFIG_OUTPUTS_DIR / name)]
    m = study.measures
    if m.ssm > 0:  # SUMO's SSM device on a share of the vehicles, drawn by SUMO itself
        thresholds = f"{m.ttc_threshold_s:g} {m.drac_threshold_mps2:g} {SSM_PET_THRESHOLD_S:g}"
        cmd += ["--device.ssm.probability", f"{m.ssm:g}", "--device.ssm.deterministic", "true",
                "--device.ssm.measures", "TTC DRAC PET", "--device.ssm.thresholds", thresholds,
                "--device.ssm.trajectories", "false", "--device.ssm.file",
                str(work_dir / SSM_FILE)]  # fmt: skip
    return cmd + list(study.options)


def start(study: Study, work_dir: Path, backend: Backend = "libsumo") -> Simulation:
    """Start SUMO on the study's files; its outputs go to ``work_dir``."""
    work_dir.mkdir(parents=True, exist_ok=True)
    extra = None
    if study.control.controller in SUMO_MODELS and study.control.share > 0:
        vtypes = sorted(study.vtypes or {*study.vtype_attrs, DEFAULT_VTYPE})
        extra = work_dir / MODEL_TYPES_FILE
        extra.write_text(model_types_xml(study, vtypes))
    cmd = command(study, work_dir, extra)
    field = functools.partial(_field_at_fault, study)
    api = connect_checked(cmd, backend, str(study.path), field, work_dir / LOG_FILE)
    tmp = tempfile.TemporaryDirectory(prefix="sumo_cavoid-")
    return StudySimulation(api, study.step_s, work_dir / SSM_FILE, tmp, study.net_file)


# how SUMO names an option it cannot take: "On processing option '--x'", "While processing
# option 'x'", and the value left over after an unknown one: "The parameter 'v' is not allowed"
_OPTION_AT_FAULT = re.compile(r"processing option '-*([^']*)'|The parameter '([^']*)' is not")


def _field_at_fault(study: Study, errors: list[str]) -> str:
    """The study's field SUMO's ``errors`` point at: ``sumo.options[i]`` for an option of the
    study's own, else the files SUMO read."""
    named = {g for m in _OPTION_AT_FAULT.finditer(" ".join(errors)) for g in m.groups() if g}
    for i, option in enumerate(study.options):
        if option in named or (option.startswith("-") and option.lstrip("-") in named):
            return f"sumo.options[{i}]"
    return "sumo.config" if study.config_file is not None else "sumo"


class StudySimulation(Simulation):
    """A running study: vehicles come and go, and the controlled ones keep SUMO's lane changing
    and junction rules (docs/studies.md section 5)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._route: dict[str, tuple[str, ...]] = {}  # the controlled vehicles' routes
        self._ignored: dict[str, str | None] = {}  # the leader each one's car following ignores
        self._ignored_of: tuple[tuple[str, ...], np.ndarray] = ((), np.zeros(0, dtype=object))

    def take_on(self, vid: str) -> None:
        """A study's controlled vehicle: SUMO keeps its lane changing and junction rules."""
        self.api.vehicle.setSpeedMode(vid, SPEED_MODE_STUDY)
        if not self.by_call:
            self.api.vehicle.subscribe(vid, (tc.VAR_ALLOWED_SPEED,))  # merges into its subscription
        self._route[vid] = tuple(self.api.vehicle.getRoute(vid))
        self._ignored[vid] = None
        # a vehicle back from a teleport may still ignore the leader it had before
        self.api.vehicle.setParameter(vid, CF_IGNORE_IDS, "")

    def let_go(self, vid: str, on_road: bool = False) -> None:
        """Forget a controlled vehicle; one still ``on_road`` is SUMO's to drive again."""
        self._route.pop(vid, None)
        taken = vid in self._ignored  # (its ignored leader may be None: it had none)
        self._ignored.pop(vid, None)
        if taken and on_road:
            vehicle = self.api.vehicle
            vehicle.setParameter(vid, CF_IGNORE_IDS, "")
            vehicle.setSpeedMode(vid, SPEED_MODE_SUMO)
            vehicle.setSpeed(vid, -1.0)

    def ignore_leaders(self, ids: tuple[str, ...], leaders: list[str | None]) -> None:
        """Make each controlled vehicle's car following in SUMO ignore its lane leader (read in
        the same state SUMO plans the next step from), so SUMO's safe speed holds it only for
        junctions, red lights, lane ends and other vehicles' right of way."""
        now = np.array(leaders, dtype=object)
        before_ids, before = self._ignored_of
        if before_ids is not ids:  # the group changed: what each one ignores, by id
            before = np.array([self._ignored[v] for v in ids], dtype=object)
        set_param = self.api.vehicle.setParameter
        for k in np.flatnonzero(now != before).tolist():  # one call per changed leader
            self._ignored[ids[k]] = leaders[k]
            set_param(ids[k], CF_IGNORE_IDS, leaders[k] or "")
        self._ignored_of = (ids, now)

    def route_of(self, vid: str) -> tuple[str, ...]:
        """A controlled vehicle's route, as it was when it was taken on."""
        return self._route.get(vid, ())

    def departed(self) -> tuple[str, ...]:
        return tuple(self.api.simulation.getDepartedIDList())

    def arrived(self) -> tuple[str, ...]:
        return tuple(self.api.simulation.getArrivedIDList())

    def teleports(self) -> int:
        """Vehicles SUMO began to teleport in the last step."""
        return int(self.api.simulation.getStartingTeleportNumber())

    def vehicle_type(self, vid: str) -> tuple[str, float]:
        """A vehicle's type id and maximum speed."""
        return self.api.vehicle.getTypeID(vid), self.api.vehicle.getMaxSpeed(vid)

    def desired_speeds(self, ids: tuple[str, ...], max_speed_mps: np.ndarray) -> np.ndarray:
        """Each vehicle's lane speed limit times its speed factor, up to its type's maximum
        (through TraCI subscribed by :meth:`take_on`, and read directly only in the step a
        vehicle was taken on)."""
        allowed = self.calls.getAllowedSpeed
        if self.by_call:
            speeds = list(map(allowed, ids))
        else:
            res = self._results
            speeds = [res[v].get(tc.VAR_ALLOWED_SPEED) for v in ids]
            speeds = [allowed(v) if s is None else s for v, s in zip(ids, speeds, strict=True)]
        return np.minimum(np.array(speeds, dtype=float), max_speed_mps)

    def expected(self) -> int:
        """Vehicles still to come or on the road (0: the demand is done)."""
        return int(self.api.simulation.getMinExpectedNumber())
