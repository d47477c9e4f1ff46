"""What build_fmu.py writes into an FMU besides the model: the Python record, the reference
result and documentation/index.html (the conventions of published FMUs, e.g. the Modelica
Reference-FMUs).  Build-side only: nothing here is bundled into the FMU.

* ``python_env_record``: the building interpreter's environment (``python_env.py`` run with
  it), stored as ``resources/python_env.json``; the status shim starts that Python in a host
  process that has none (``fmu_src/status_shim/start_python.c``);
* ``reference_result``: the default experiment run through fmpy in a child process, every
  output at 100 intervals, as ``documentation/<modelIdentifier>_ref.csv`` (the integrator of
  the absorber does not stop at communication points, so the values at those times are those
  of the run at the default experiment's own step);
* ``index_html``: documentation/index.html from the built modelDescription.xml (the variables
  the slave registered: names, causality, variability, units, start values, descriptions --
  the same source as the modelDescription), the model's README (its first paragraph says what
  it is), the model's coupling notes, the Python record and the reference result.
"""
from __future__ import annotations

import csv
import html
import io
import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROBE = HERE / "status_shim" / "python_env.py"
#: the environment variable the status shim reads (start_python.c: OVERRIDE_VARIABLE)
OVERRIDE_VARIABLE = "BISTABLE_ABSORBER_PYTHON"
#: intervals of the reference result over the default experiment
REFERENCE_INTERVALS = 100


# -- the Python record -------------------------------------------------------------------------
def python_env_record(requires=("numpy",), python=None) -> dict:
    """The environment of ``python`` (default: this interpreter) as the shim reads it, with
    ``requires``: the modules the FMU's slave imports from it (checked to be there)."""
    python = python or sys.executable
    proc = subprocess.run([python, str(PROBE), *requires], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"describing the Python environment failed ({python} {PROBE}):\n"
                           f"{proc.stderr}")
    env = json.loads(proc.stdout)
    missing = [m for m, found in env.get("modules", {}).items() if found is None]
    if missing:
        raise RuntimeError(f"the building interpreter {python} lacks {', '.join(missing)}: "
                           "the FMU could not run in it")
    env["requires"] = list(requires)
    env["recorded_by"] = "build_fmu.py"
    env["recorded_at"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    env["override_variable"] = OVERRIDE_VARIABLE
    return env


# -- the reference result ---------------------------------------------------------------------
_REFERENCE_RUN = r"""
import csv, sys
from fmpy import read_model_description, simulate_fmu
fmu, out, intervals = sys.argv[1], sys.argv[2], int(sys.argv[3])
md = read_model_description(fmu)
de = md.defaultExperiment
start = float(de.startTime or 0.0)
stop = float(de.stopTime)
names = [v.name for v in md.modelVariables if v.causality == "output"]
res = simulate_fmu(fmu, start_time=start, stop_time=stop, output_interval=(stop - start) / intervals,
                   relative_tolerance=None if de.tolerance is None else float(de.tolerance),
                   output=names)
# an FMI 3.0 array is one column per element, named as FMI 2.0's variables (KE[1], ...)
columns = ["time"]
for name in names:
    shape = res.dtype[name].shape
    columns += [f"{name}[{i}]" for i in range(1, shape[0] + 1)] if shape else [name]
with open(out, "w", newline="") as f:
    w = csv.writer(f, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n")
    w.writerow(columns)
    for row in res:
        values = [v for x in row for v in (x.ravel() if hasattr(x, "ravel") and x.shape else [x])]
        w.writerow([float(x) if isinstance(x, float) else int(x) for x in values])
"""


def reference_result(fmu_path, tmp_dir) -> str:
    """Run the FMU's default experiment through fmpy in a child process (which also fills
    numba's compile cache) and return the CSV text: time and every output, quoted names,
    values with all their digits."""
    out = Path(tmp_dir) / "reference.csv"
    subprocess.run([sys.executable, "-c", _REFERENCE_RUN, str(fmu_path), str(out),
                    str(REFERENCE_INTERVALS)], check=True)
    return out.read_text()  # csv writes repr(float): round-trips exactly


def read_reference(text: str) -> dict:
    """A reference CSV as {name: list of floats}."""
    rows = list(csv.reader(io.StringIO(text)))
    names = rows[0]
    return {name: [float(r[i]) for r in rows[1:]] for i, name in enumerate(names)}


# -- documentation/index.html ---------------------------------------------------------------------
def _inline(text: str) -> str:
    """A line of the model README (markdown) as HTML: escaped, `code`, **bold**."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)


def readme_intro(readme: Path) -> str:
    """The first paragraph of a model's README.md (after its title), as HTML."""
    if not readme.is_file():
        return ""
    paragraphs, current = [], []
    for line in readme.read_text().splitlines():
        if line.startswith("#"):
            if current:
                break
            continue
        if not line.strip():
            if current:
                paragraphs.append(" ".join(current))
                current = []
                break
            continue
        current.append(line.strip())
    if current:
        paragraphs.append(" ".join(current))
    return "".join(f"<p>{_inline(p)}</p>\n" for p in paragraphs)


def model_variables(model_description: bytes) -> list[dict]:
    """The ScalarVariables of a modelDescription.xml, in order."""
    root = ET.fromstring(model_description)
    out = []
    if root.get("fmiVersion", "").startswith("3"):  # FMI 3.0: the type is the element
        named = {v.get("valueReference"): v.get("name") for v in root.find("ModelVariables")}
        for v in root.find("ModelVariables"):
            dims = [named.get(d.get("valueReference")) or d.get("start")
                    for d in v.iter("Dimension")]
            out.append({"name": v.get("name"), "valueReference": v.get("valueReference"),
                        "causality": v.get("causality", "local"),
                        "variability": v.get("variability", "continuous"),
                        "type": v.tag + "".join(f"[{d}]" for d in dims),
                        "unit": v.get("unit", ""), "start": v.get("start", ""),
                        "description": v.get("description", "")})
        return out
    for sv in root.iter("ScalarVariable"):
        typ = next(iter(sv))
        out.append({"name": sv.get("name"), "valueReference": sv.get("valueReference"),
                    "causality": sv.get("causality", "local"),
                    "variability": sv.get("variability", "continuous"),
                    "type": typ.tag, "unit": typ.get("unit", ""), "start": typ.get("start", ""),
                    "description": sv.get("description", "")})
    return out


def _grouped(variables):
    """Runs of array elements NAME[1]..NAME[n] with the same causality as one row each."""
    rows, i = [], 0
    while i < len(variables):
        v = variables[i]
        m = re.fullmatch(r"(.+)\[(\d+)\]", v["name"])
        j = i + 1
        if m:
            while (j < len(variables)
                   and re.fullmatch(re.escape(m.group(1)) + r"\[\d+\]", variables[j]["name"])
                   and variables[j]["causality"] == v["causality"]):
                j += 1
        if j - i > 1:
            last = re.fullmatch(r".+\[(\d+)\]", variables[j - 1]["name"]).group(1)
            rows.append({**v, "name": f"{m.group(1)}[{m.group(2)}]..{m.group(1)}[{last}]",
                         "valueReference": f"{v['valueReference']}..{variables[j - 1]['valueReference']}",
                         "start": "", "description": re.sub(r"\b" + m.group(2) + r"\b", "n",
                                                            v["description"], count=1)})
        else:
            rows.append(v)
        i = j
    return rows


_CAUSALITY_ORDER = ("input", "parameter", "structuralParameter", "calculatedParameter", "output",
                    "local", "independent")


def _table(headers, rows) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>\n" for row in rows)
    return f"<table>\n<tr>{head}</tr>\n{body}</table>\n"


def index_html(model_description: bytes, *, readme: Path, notes_html: str = "",
               build_summary: str = "", env: dict | None = None,
               reference_name: str | None = None, reference_text: str | None = None,
               status_shim: bool = True) -> str:
    """documentation/index.html of an FMU (see the module docstring)."""
    root = ET.fromstring(model_description)
    cs = root.find("CoSimulation")
    model_id = cs.get("modelIdentifier") if cs is not None else root.get("modelName")
    name = root.get("modelName")
    esc = html.escape
    variables = model_variables(model_description)
    rows = []
    for causality in _CAUSALITY_ORDER:
        for v in _grouped([v for v in variables if v["causality"] == causality]):
            rows.append([f"<code>{esc(v['name'])}</code>", esc(v["causality"]),
                         esc(v["variability"]), esc(v["type"]), esc(v["unit"] or "–"),
                         esc(v["start"]), esc(v["valueReference"]), esc(v["description"])])
    de = root.find("DefaultExperiment")
    parts = [f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{esc(name)}</title>
<style>
body {{ font-family: sans-serif; max-width: 60em; margin: 2em auto; line-height: 1.4; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }}
th {{ background: #eee; }}
code, pre {{ background: #f4f4f4; }}
pre {{ padding: 0.5em; overflow-x: auto; }}
</style>
</head>
<body>
<h1>{esc(name)}</h1>
<p><i>{esc(root.get("description", ""))}</i></p>
""", readme_intro(readme),
             f"<p>FMI {esc(root.get('fmiVersion', ''))} Co-Simulation, model identifier "
             f"<code>{esc(model_id)}</code>, {'GUID' if root.get('guid') else 'instantiationToken'} "
             f"<code>{esc(root.get('guid') or root.get('instantiationToken') or '')}</code>, "
             f"generated by {esc(root.get('generationTool', ''))} on "
             f"{esc(root.get('generationDateAndTime', ''))}"
             f"{'; ' + esc(build_summary) if build_summary else ''}.</p>\n"]
    if cs is not None:
        flags = [k for k in ("canHandleVariableCommunicationStepSize", "canGetAndSetFMUstate",
                             "canSerializeFMUstate", "canGetAndSetFMUState",
                             "canSerializeFMUState", "needsExecutionTool",
                             "canInterpolateInputs") if cs.get(k) == "true"]
        parts.append(f"<p>Capabilities: {', '.join(f'<code>{f}</code>' for f in flags)}.</p>\n")
    if de is not None:
        parts.append("<p>Default experiment: " + ", ".join(
            f"{k} = {esc(de.get(k))}" for k in ("startTime", "stopTime", "stepSize", "tolerance")
            if de.get(k) is not None) + ".</p>\n")
    parts.append("<h2>Variables</h2>\n")
    parts.append(_table(["name", "causality", "variability", "type", "unit", "start",
                         "value reference", "description"], rows))
    if notes_html:
        parts.append(notes_html)
    parts.append(_python_section(env, status_shim))
    if reference_name and reference_text:
        ref = read_reference(reference_text)
        last = {k: v[-1] for k, v in ref.items()}
        shown = [k for k in ("KE_mid_max", "t_KE_mid_max", "energy_error", "y_impactor",
                             "F_striker", "y_carriage", "v_carriage") if k in last]
        parts.append(f"""<h2>Reference result</h2>
<p><a href="{esc(reference_name)}"><code>{esc(reference_name)}</code></a>: the default
experiment (start values as in the table above) run through fmpy when the FMU was built:
time and every output at {len(ref['time']) - 1} equal intervals from startTime to stopTime,
names quoted, all 17 significant digits. A host that runs the same experiment should reproduce
it (the absorber's results do not depend on the communication step, so a host may use the
default experiment's stepSize; with an <code>F_ext</code> port the steps end at communication
points, so use the same intervals). At stopTime:
{', '.join(f'<code>{esc(k)}</code> = {last[k]!r}' for k in shown) or 'see the file'}.</p>
""")
    parts.append("</body>\n</html>\n")
    return "".join(parts)


def _python_section(env, status_shim) -> str:
    esc = html.escape
    if not env:
        return ""
    modules = env.get("modules") or {}
    mods = ", ".join(f"{esc(m)} {esc((info or {}).get('version', '?'))}"
                     for m, info in modules.items())
    start = (f"""<p>In a host process that has no Python of its own (a C or C++ tool such as
fmusim, OMSimulator, Dymola or a custom master; tested: the project's C host and ecos's command
line, with no environment variable at all) the FMU's binary starts this Python by itself: it loads <code>{esc(env.get('libpython') or '?')}</code>,
starts the interpreter <code>{esc(env.get('executable') or '?')}</code> the way it starts itself
(its virtual environment and <code>.pth</code> files included; the host's
<code>PYTHONHOME</code>/<code>PYTHONPATH</code> are ignored) and checks that
{', '.join(f'<code>{esc(m)}</code>' for m in env.get('requires', []))} can be imported. Nothing
has to be set on the machine that built the FMU, or on one with the same environment at the
same paths. Elsewhere, set <code>{OVERRIDE_VARIABLE}</code> to a Python {esc(env.get('abi', ''))}
interpreter that has those packages (e.g.
<code>{OVERRIDE_VARIABLE}=/opt/venv/bin/python</code>; a virtual environment's directory, or a
JSON file in the format of <code>resources/python_env.json</code>, also work). Where that Python
cannot be started, the instantiate function (<code>fmi2Instantiate</code>,
<code>fmi3InstantiateCoSimulation</code>) returns NULL and logs (an error) what it tried
and this variable.</p>
""" if status_shim else """<p>This FMU was built without its status shim: its Linux binary is
pythonfmu's own library, which needs a host process that already has Python (or libpython
preloaded and <code>PYTHONHOME</code>/<code>PYTHONPATH</code> set by hand).</p>
""")
    return f"""<h2>The Python it needs</h2>
<p>The model is Python code (pythonfmu {esc(_pythonfmu_version())}, bundled in
<code>resources/</code>) and runs in a CPython interpreter with {mods or 'numpy'}. Recorded
when the FMU was built (<code>resources/python_env.json</code>): Python
{esc(env.get('python_version', '?'))}, interpreter <code>{esc(env.get('executable') or '?')}</code>
(prefix <code>{esc(env.get('prefix', '?'))}</code>, base prefix
<code>{esc(env.get('base_prefix', '?'))}</code>).</p>
<p>In a Python host (fmpy, libcosimpy, ecospy, PyFMI, ...) the FMU uses that host's own
interpreter, which must have these packages.</p>
{start}"""


def _pythonfmu_version() -> str:
    try:
        import pythonfmu
        return pythonfmu.__version__
    except Exception:  # pragma: no cover - build_fmu needs pythonfmu anyway
        return "?"


# -- model notes -----------------------------------------------------------------------------------
def absorber_notes(n_layers, outputs, force_input, drive_input=False) -> str:
    """The absorber's coupling recipe (docs/cosim.md, "Wiring the absorber into another master")."""
    if drive_input:
        return _DRIVE_NOTES
    if not force_input:
        return """<h2>Use in a system simulation</h2>
<p>This build has no coupling port: the impact is free (no external force). Build with
<code>python build_fmu.py --force-input</code> for the input <code>F_ext</code>, an external
force on the impactor (striker), to couple the absorber to other FMUs.</p>
<p><code>M</code> and <code>V</code> are read once, when initialisation ends
(fmi2ExitInitializationMode, fmi3ExitInitializationMode: the instant of impact); a later change
is refused with a warning. Results do not depend on the
communication step size.</p>
"""
    return """<h2>Use in a system simulation: the coupling recipe</h2>
<p>This build has the coupling port <code>F_ext</code> [N]: an external force on the impactor
(the striker), positive away from the wall, held over each communication step; the absorber
ends its internal steps at every communication point. Its outputs do not depend directly on
<code>F_ext</code>, so a loop through a feed-through partner has no algebraic part.</p>
<p>Couple it through a <b>compliant</b> element (a suspension), never through the stiff Hertz
contact, which stays inside the absorber. With this project's DropCarriage FMU (a drop-tower
carriage on a suspension) the wiring is:</p>
<table>
<tr><th>from</th><th>to</th></tr>
<tr><td><code>DropCarriage.F_striker</code> [N]</td><td><code>BistableAbsorber.F_ext</code></td></tr>
<tr><td><code>BistableAbsorber.y_impactor</code> [m]</td><td><code>DropCarriage.y_striker</code></td></tr>
<tr><td><code>BistableAbsorber.v_impactor</code> [m/s]</td><td><code>DropCarriage.v_striker</code></td></tr>
</table>
<p>Parameters of the drop-tower example: absorber <code>M</code> = 0.05 kg (striker),
<code>V</code> = 1.5 V0 = 5.385 m/s; carriage <code>Mc</code> = 0.15 kg, <code>k_s</code> = 2e4 N/m,
<code>c_s</code> = 4 N s/m, <code>g</code> = 9.81 m/s2, <code>M_striker</code> = the absorber's
<code>M</code>, <code>V</code> = the absorber's <code>V</code>; duration T_s = 83.8 ms. Explicit
(Jacobi) coupling at H = 5e-6 s stays within 1e-3 of the monolithic solution for
<code>KE_mid_max</code> and the peak contact force in this project's master, which re-reads
<code>F_striker</code> after setting the striker's motion; a master that does not (libcosim's
fixed-step algorithm) needs H = 1e-6 s. The kinematic port (<code>--drive-input</code>) reaches
1e-3 at H = 1e-4 s in either master (docs/cosim.md). Unstable beyond H ~ 2e-3 s.
<code>contact_force_max</code> is the continuous-time peak contact force.</p>
"""


_DRIVE_NOTES = """<h2>Use in a system simulation: the kinematic port</h2>
<p>This build has the kinematic coupling port: the compliant element (a spring
<code>k_drive</code> [N/m] and a damper <code>c_drive</code> [N s/m], parameters) is inside the
absorber, between the impactor (striker) and a driving body whose motion the partner gives
at the start of each communication step: <code>y_drive</code> [m], <code>v_drive</code> [m/s],
<code>a_drive</code> [m/s2] (positive away from the wall). Inside the step the absorber
extrapolates it, y + v tau + a tau^2/2, so the coupling is second order in the step. Inputs
are applied at the first step (fmi2DoStep, fmi3DoStep) after they change (a master may sub-step the absorber with
them unchanged). <code>F_ext</code> [N] stays for a constant force on the impactor (its weight,
-M g).</p>
<p>Outputs for the partner: <code>F_drive</code> [N], the force of the spring and damper on the
impactor (the partner feels -F_drive), and <code>dF_drive</code> [N/s], its time derivative, both
at the communication point from the absorber's own state: they do not depend directly on any
input (ModelStructure lists none), so the result does not depend on the order in which a master
sets and reads. <code>contact_force_max</code> is the continuous-time peak contact force.</p>
<table>
<tr><th>from</th><th>to</th></tr>
<tr><td><code>DropCarriage.y_carriage</code> [m]</td><td><code>BistableAbsorber.y_drive</code></td></tr>
<tr><td><code>DropCarriage.v_carriage</code> [m/s]</td><td><code>BistableAbsorber.v_drive</code></td></tr>
<tr><td><code>DropCarriage.a_carriage</code> [m/s2]</td><td><code>BistableAbsorber.a_drive</code></td></tr>
<tr><td><code>BistableAbsorber.F_drive</code> [N]</td><td><code>DropCarriage.F_drive</code></td></tr>
<tr><td><code>BistableAbsorber.dF_drive</code> [N/s]</td><td><code>DropCarriage.dF_drive</code></td></tr>
</table>
<p>with the carriage built with <code>--port kinematic</code>; start values: absorber
<code>F_ext</code> = -M g, <code>y_drive</code> = 0, <code>v_drive</code> = -V, <code>a_drive</code> = -g.
Measured against the monolithic solution in docs/cosim.md (libcosim's and this project's
fixed-step masters).</p>
"""


def carriage_notes(port="force") -> str:
    if port == "kinematic":
        return """<h2>Use in a system simulation: the kinematic port</h2>
<p>The partner of the absorber's kinematic port (<code>--drive-input</code>): inputs
<code>F_drive</code> [N] (the force the absorber's spring and damper exert on its striker; the
carriage feels -F_drive) and <code>dF_drive</code> [N/s], applied as F + dF tau over the step
(the carriage is advanced exactly); outputs <code>y_carriage</code>, <code>v_carriage</code>,
<code>a_carriage</code> (the acceleration with the force extrapolated to the step's end), which
connect to the absorber's <code>y_drive</code>, <code>v_drive</code>, <code>a_drive</code>. No
output depends directly on an input. The suspension is the absorber's (k_drive, c_drive).</p>
"""
    return """<h2>Use in a system simulation: the coupling recipe</h2>
<p>The carriage drives the absorber's striker through its suspension. Connect
<code>F_striker</code> [N] to the absorber's <code>F_ext</code> (the absorber built with
<code>--force-input</code>), and the absorber's <code>y_impactor</code> [m] and
<code>v_impactor</code> [m/s] to <code>y_striker</code> and <code>v_striker</code>. The force
outputs depend directly on <code>y_striker</code>, <code>v_striker</code> (declared in
ModelStructure): after fmi2DoStep set the striker's new position and velocity, then read
<code>F_striker</code>. Set <code>M_striker</code> and <code>V</code> to the absorber's
<code>M</code> and <code>V</code>. A step longer than <code>max_step_size</code> (0 = no limit)
returns fmi2Discard.</p>
"""
