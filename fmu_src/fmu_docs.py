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


def reference_result(fmu_path, tmp_dir, intervals: int = REFERENCE_INTERVALS) -> str:
    """Run the FMU's default experiment through fmpy in a child process (which also fills
    numba's compile cache) and return the CSV text: time and every output at ``intervals``
    equal intervals, quoted names, values with all their digits."""
    out = Path(tmp_dir) / f"reference_{intervals}.csv"
    subprocess.run([sys.executable, "-c", _REFERENCE_RUN, str(fmu_path), str(out),
                    str(intervals)], check=True)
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
               status_shim: bool = True, pictures=(), runtime: dict | None = None) -> str:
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
    if "documentation/schematic.svg" in pictures:
        parts.append('<p><img src="schematic.svg" alt="the block: impactor, Hertz contact, '
                     'chain of layers, wall; its inputs and outputs"></p>\n')
    parts.append(quick_start(model_description))
    if "documentation/reference.png" in pictures:
        parts.append('<p><img src="reference.png" alt="the reference experiment\'s curves '
                     'against time"></p>\n')
    parts.append("<h2>Variables</h2>\n")
    parts.append(_table(["name", "causality", "variability", "type", "unit", "start",
                         "value reference", "description"], rows))
    if notes_html:
        parts.append(notes_html)
    parts.append(_runtime_section(env, runtime) if runtime else _python_section(env, status_shim))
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
1e-3 at H = 1e-4 s in either master (measured in the project's co-simulation notes). Unstable
beyond H ~ 2e-3 s.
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
Measured against the monolithic solution in libcosim's and the project's fixed-step
masters.</p>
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


# -- pictures: the block's schematic and the reference experiment's curves -------------------------
#: the reference curves, by preference (the absorber's; the carriage's); else the first outputs
_CURVES = (("KE_mid", "J", "kinetic energy of layer N/2"),
           ("contact_force", "N", "Hertz contact force"),
           ("energy_error", "1", "energy balance error (relative)"),
           ("y_carriage", "m", "carriage position"), ("F_striker", "N", "force on the striker"))


#: intervals of the reference experiment's curves (finer than the CSV's: the contact's pulses
#: last a few hundredths of T_s)
CURVE_INTERVALS = 2000


def pictures(model_description: bytes, reference_text: str | None, schematic: bool,
             fmu_path=None, tmp_dir=None) -> dict:
    """documentation/schematic.svg (the block: impactor, contact, chain, wall and its ports
    with units; ``schematic``: a model with such a drawing, the absorber) and
    documentation/reference.png (the reference experiment's curves: from a run of
    ``fmu_path`` at CURVE_INTERVALS where given, else from the reference result), by name ->
    bytes."""
    files = {}
    if schematic:
        files["documentation/schematic.svg"] = schematic_svg(model_description).encode()
    if reference_text:
        curves = (reference_result(fmu_path, tmp_dir, CURVE_INTERVALS) if fmu_path and tmp_dir
                  else reference_text)
        png = reference_png(model_description, curves)
        if png:
            files["documentation/reference.png"] = png
    return files


def schematic_svg(model_description: bytes) -> str:
    """The absorber as a picture: wall, N layers (masses, bistable springs and dampers), the
    Hertz contact and the impactor (M, V), its inputs on the left and outputs on the right."""
    esc = html.escape
    variables = model_variables(model_description)
    ports = {c: [v for v in _grouped([v for v in variables if v["causality"] == c])]
             for c in ("input", "output")}
    n = (next((v["start"] for v in variables if v["name"] == "N" and v["start"]), "")
         or str(sum(bool(re.fullmatch(r"KE\[\d+\]", v["name"])) for v in variables) or "N"))
    rows = max(len(ports["input"]), len(ports["output"]))
    height = 230 + 16 * rows
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="900" height="{height}" '
           'font-family="sans-serif" font-size="12">',
           '<rect x="0" y="0" width="900" height="100%" fill="white"/>',
           # the wall, hatched
           '<line x1="660" y1="40" x2="660" y2="150" stroke="black" stroke-width="4"/>']
    out += [f'<line x1="660" y1="{y}" x2="672" y2="{y - 12}" stroke="black"/>'
            for y in range(52, 151, 14)]
    out.append('<text x="650" y="170" text-anchor="middle">wall</text>')
    # the chain: layers as masses between springs, layer 1 at the wall
    x = 640
    for label in ("1", "2", "…", "N/2", "…", str(n)):
        out.append(_spring(x - 40, x, 95))
        out.append(f'<rect x="{x - 64}" y="75" width="24" height="40" fill="#cde" stroke="black"/>')
        out.append(f'<text x="{x - 52}" y="130" text-anchor="middle">{esc(label)}</text>')
        x -= 64
    out.append(f'<text x="{x - 140}" y="20">chain of N = {esc(n)} layers: mass m, bistable '
               'spring F_L(u) = b1 u + b2 u² + b3 u³, intersite damping η</text>')
    # the Hertz contact and the impactor
    out.append(f'<path d="M {x - 2} 95 q -10 -14 -20 0 q -10 14 -20 0" fill="none" stroke="#a33" '
               'stroke-width="2"/>')
    out.append(f'<text x="{x - 22}" y="150" text-anchor="middle" fill="#a33">Hertz contact '
               '(K_c, push only)</text>')
    out.append(f'<rect x="{x - 100}" y="65" width="56" height="60" fill="#eca" stroke="black"/>')
    out.append(f'<text x="{x - 72}" y="100" text-anchor="middle">M</text>')
    out.append(f'<line x1="{x - 140}" y1="45" x2="{x - 60}" y2="45" stroke="black" '
               'marker-end="url(#arrow)"/>')
    out.append(f'<text x="{x - 100}" y="38" text-anchor="middle">impact speed V</text>')
    out.insert(1, '<defs><marker id="arrow" markerWidth="8" markerHeight="8" refX="7" refY="4" '
               'orient="auto"><path d="M0,0 L8,4 L0,8 z"/></marker></defs>')
    for side, x0, anchor in (("input", 10, "start"), ("output", 700, "start")):
        out.append(f'<text x="{x0}" y="190" font-weight="bold">{side}s</text>')
        for k, v in enumerate(ports[side]):
            unit = f" [{v['unit']}]" if v["unit"] else ""
            out.append(f'<text x="{x0}" y="{206 + 16 * k}" text-anchor="{anchor}">'
                       f'{esc(v["name"])}{esc(unit)}</text>')
    out.append("</svg>\n")
    return "\n".join(out)


def _spring(x0, x1, y) -> str:
    """A zigzag spring from x0 to x1 at height y (SVG path)."""
    step = (x1 - x0) / 8
    points = [f"{x0},{y}"] + [f"{x0 + step * (k + 0.5):.1f},{y + (8 if k % 2 else -8)}"
                              for k in range(7)] + [f"{x1},{y}"]
    return f'<polyline points="{" ".join(points)}" fill="none" stroke="black"/>'


def reference_png(model_description: bytes, reference_text: str) -> bytes | None:
    """The reference experiment's curves against time (matplotlib, PNG); None where the
    reference has none of the outputs to draw."""
    ref = read_reference(reference_text)
    units = {v["name"]: v["unit"] for v in model_variables(model_description)}
    curves = [c for c in _CURVES if c[0] in ref][:3]
    if not curves:
        curves = [(k, units.get(k, ""), k) for k in list(ref)[1:4]]
    if not curves:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = [1e3 * x for x in ref["time"]]
    fig, axes = plt.subplots(len(curves), 1, figsize=(7, 2.1 * len(curves)), sharex=True)
    for ax, (name, unit, what) in zip(list(getattr(axes, "flat", [axes])), curves):
        ax.plot(t, ref[name], lw=1.2)
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        ax.set_title(what, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    ax.set_xlabel("time [ms]")
    fig.suptitle(f"the reference experiment (the default experiment), {len(t) - 1} "
                 "communication points", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


# -- quick start ---------------------------------------------------------------------------------
def quick_start(model_description: bytes) -> str:
    """How to run this FMU from fmpy and from a C host (fmusim, or the FMI calls themselves)."""
    esc = html.escape
    root = ET.fromstring(model_description)
    fmi3 = root.get("fmiVersion", "").startswith("3")
    name = root.get("modelName")
    variables = model_variables(model_description)
    inputs = [v for v in variables if v["causality"] == "input" and v["start"]][:2]
    outputs = [v["name"] for v in variables if v["causality"] == "output"
               and not v["name"].endswith("]")][:2]
    de = root.find("DefaultExperiment")
    stop = de.get("stopTime") if de is not None else "1.0"
    starts = ", ".join(f'"{v["name"]}": {v["start"]}' for v in inputs)
    vr = {v["name"]: v["valueReference"] for v in variables}
    get = "fmi3GetFloat64" if fmi3 else "fmi2GetReal"
    calls = ("fmi3InstantiateCoSimulation, fmi3EnterInitializationMode, "
             "fmi3ExitInitializationMode, then fmi3DoStep and fmi3GetFloat64 each step, "
             "fmi3Terminate, fmi3FreeInstance" if fmi3 else
             "fmi2Instantiate (fmi2CoSimulation, the GUID of modelDescription.xml), "
             "fmi2SetupExperiment, fmi2EnterInitializationMode, fmi2ExitInitializationMode, then "
             "fmi2DoStep and fmi2GetReal each step, fmi2Terminate, fmi2FreeInstance")
    return f"""<h2>Quick start</h2>
<p><b>From Python</b> (<code>pip install fmpy</code>):</p>
<pre>from fmpy import simulate_fmu
r = simulate_fmu("{esc(name)}.fmu", start_values={{{esc(starts)}}}, stop_time={esc(stop)},
                 output={esc(repr(outputs))})
print(r[{esc(repr(outputs[0]) if outputs else "'time'")}][-1])</pre>
<p><b>From a C host</b>, e.g. the Modelica Association's fmusim:</p>
<pre>fmusim --interface-type cs --stop-time {esc(stop)} --output-file out.csv {esc(name)}.fmu</pre>
<p>or your own master: load <code>binaries/{'x86_64-linux' if fmi3 else 'linux64'}/{esc(name)}.so</code>
and call {calls}; read the outputs by value reference ({', '.join(
        f'<code>{esc(o)}</code> = {esc(vr[o])}' for o in outputs)}; the table below has them
all) with <code>{get}</code>. Every call returns an error with a logged message for a bad value
or a call out of order.</p>
"""


# -- a self-contained build's runtime ---------------------------------------------------------------
def _license_text(entry) -> str:
    texts = []
    for f in entry.get("license_files") or ([entry["license_file"]] if entry.get("license_file")
                                            else []):
        try:
            texts.append(f"==> {Path(f).name} <==\n" + Path(f).read_text(errors="replace"))
        except OSError:
            pass
    return "\n\n".join(texts)


def runtime_documentation(info: dict) -> dict:
    """documentation/runtime.html (what a self-contained FMU carries and what the target
    needs) and documentation/licenses/<name>.txt, by name -> bytes."""
    esc = html.escape
    files, rows = {}, []
    for entry in info["bundled"]:
        text = _license_text(entry)
        link = ""
        if text:
            fname = re.sub(r"[^A-Za-z0-9_.-]+", "_", entry["name"]) + ".txt"
            files[f"documentation/licenses/{fname}"] = text.encode()
            link = f' (<a href="licenses/{esc(fname)}">text</a>)'
        rows.append([esc(entry["name"]), esc(str(entry["version"])),
                     esc(entry["license"]) + link])
    minimum = info.get("minimum") or {}
    glibc = minimum.get("GLIBC", "unknown")
    cxx = minimum.get("GLIBCXX", "unknown")
    baseline = ", ".join(info.get("numpy_cpu_baseline") or []) or "unknown"
    left = ", ".join(info.get("left_out_modules") or []) or "none"
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>The runtime this FMU carries</title>
<style>body {{ font-family: sans-serif; max-width: 60em; margin: 2em auto; line-height: 1.4; }}
table {{ border-collapse: collapse; }} th, td {{ border: 1px solid #bbb; padding: 0.2em 0.5em; }}
</style></head><body>
<h1>The runtime this FMU carries</h1>
<p>This FMU is self-contained: it carries the Python it runs on in
<code>resources/runtime/</code> (a CPython installation: interpreter, shared libpython, the
standard library, the packages below) and its compiled core (numba's cache, compiled for
{esc(' and '.join(info.get('numba_cpus') or ['generic']))} x86-64 CPUs, the first this machine
has chosen at start, in <code>resources/</code>). In a host without Python its binary starts that
runtime and no other Python on the machine (it reads none of the machine's Python installations,
site-packages, <code>PYTHON*</code> variables or <code>BISTABLE_ABSORBER_PYTHON</code>). In a
Python host the FMU runs in the host's interpreter: the host's packages where it has them, the
FMU's where it lacks them and is Python {esc(info['abi'])}.</p>
<h2>What the target machine needs</h2>
<ul>
<li>Linux on x86-64 with glibc {esc(glibc)} or newer (the newest GLIBC symbol version any
bundled file needs) and libstdc++ with GLIBCXX {esc(cxx)} or newer (what every C++ FMI host
has);</li>
<li>a CPU with {esc(baseline)} (numpy's baseline; the compiled core runs on any x86-64: SSE2
where the CPU lacks AVX2);</li>
<li>{info['unpacked_bytes'] / 1e6:.0f} MB of disk where the host unpacks the FMU, and a writable
per-user cache (<code>~/.cache/bistable_absorber</code>, or <code>$BISTABLE_ABSORBER_CACHE</code>)
where the compiled core is copied at the first instantiation (about 1 MB).</li>
</ul>
<h2>Bundled software</h2>
{_table(["software", "version", "license"], rows)}
<p>Left out of the standard library: the test suite, IDLE, Tk, turtle, ensurepip, lib2to3 and
the extension modules {esc(left)} (their libraries may be missing on a target; nothing of the
FMU imports them).</p>
</body></html>
"""
    files["documentation/runtime.html"] = page.encode()
    return files


def _runtime_section(env: dict, runtime: dict) -> str:
    esc = html.escape
    mods = ", ".join(f"{esc(e['name'])} {esc(str(e['version']))}" for e in runtime["bundled"]
                     if not e["name"].endswith((".so", ".so.1", ".so.6", ".so.8")) and
                     ".so" not in e["name"])
    return f"""<h2>What it runs on</h2>
<p><b>Self-contained</b>: the model is Python code that runs on the CPython runtime this FMU
carries ({mods}; <a href="runtime.html">runtime.html</a> lists every piece with its license
and what the machine needs: Linux x86-64, glibc {esc((runtime.get('minimum') or {}).get('GLIBC', '?'))}
or newer). Nothing has to be installed: a host without Python (fmusim, OMSimulator, a C/C++
master) runs it as it is, and its first instantiation loads the compiled core shipped inside
(nothing is compiled). In a Python host (fmpy, libcosimpy, ...) it runs in the host's
interpreter, with the host's packages where it has them and its own where the host lacks them
and is Python {esc(env.get('abi', ''))}; where the host is another Python version and lacks
them, the instantiate function returns NULL and logs both versions.</p>
"""
