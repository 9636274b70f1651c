"""Starting SUMO on a study's own files (docs/studies.md section 5).

SUMO reads the user's configuration, network and routes as they are; the tool adds only its own
options (:data:`TOOL_OPTIONS`): collision detection that keeps both vehicles, the run's tripinfo
and log in the run's folder, and the study's step and end. A study driven by one of SUMO's
models gets, besides, an additional file of copies of the vehicle types with that model, which
the chosen vehicles are switched to.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from sumo_cavoid.scenario.model import SUMO_MODELS
from sumo_cavoid.scenario.study import DEFAULT_VTYPE, Study
from sumo_cavoid.sim import Backend, Simulation, _labels, libsumo, sumo_binary, sumo_home

TRIPINFO_FILE = "tripinfo.xml"
LOG_FILE = "sumo.log"
MODEL_TYPES_FILE = "model_types.add.xml"
TOOL_OPTIONS = (
    "--collision.action", "warn",  # keep both vehicles: the collision is counted, not hidden
    "--collision.mingap-factor", "0",  # physical contact only
    "--collision.check-junctions", "true",
    "--no-step-log", "true",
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
    if adds and (extra_additional is not None or study.config_file is None):
        cmd += ["-a", ",".join(adds)]  # on the command line it replaces the config's list
    cmd += ["--step-length", f"{study.step_s:g}"]
    if study.end_s is not None:
        cmd += ["--end", f"{study.end_s:g}"]
    cmd += [*TOOL_OPTIONS, "--tripinfo-output", str(work_dir / TRIPINFO_FILE),
            "--log", str(work_dir / LOG_FILE), *study.options]  # fmt: skip
    return cmd


def start(study: Study, work_dir: Path, backend: Backend = "libsumo") -> Simulation:
    """Start SUMO on the study's files; its outputs go to ``work_dir``."""
    work_dir.mkdir(parents=True, exist_ok=True)
    extra = None
    if study.control.controller in SUMO_MODELS and study.control.share > 0:
        vtypes = sorted(study.vtypes or {*study.vtype_attrs, DEFAULT_VTYPE})
        extra = work_dir / MODEL_TYPES_FILE
        extra.write_text(model_types_xml(study, vtypes))
    cmd = command(study, work_dir, extra)
    tmp = tempfile.TemporaryDirectory(prefix="sumo_cavoid-")
    if backend == "traci":
        import traci as api

        os.environ.setdefault("SUMO_HOME", sumo_home())
        api.start(cmd, label=f"sumo_cavoid-{next(_labels)}")
    else:
        api = libsumo()
        api.start(cmd)
    return Simulation(api, study.step_s, Path(tmp.name) / "ssm.xml", tmp, study.net_file)
