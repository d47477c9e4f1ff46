"""The coupled system as a standard file: an SSP 1.0 package (System Structure and
Parameterization, Modelica Association) that any SSP tool runs unchanged.

    write_ssp("drop_tower.ssp")                       # the drop tower, kinematic port, H = 1e-4 s
    write_ssp("mine.ssp", partner="X.fmu", connections=[("X.y", "absorber.y_drive"), ...])
    read_ssp("drop_tower.ssp")                        # what a master needs from it

The package: ``SystemStructure.ssd`` (the components, their connectors with units, the
connections, the units' SI definitions, a DefaultExperiment from 0 to the example's T_s with
the recommended step as libcosim's fixed-step annotation; the same step as OMSimulator's
fixed-step master on the system, and in the SSD's description the command line OMSimulator
needs for the stop time), ``resources/`` with the two FMUs and
one parameter set (``.ssv``) per component holding every start value of the example (ports.Port's
recipe), bound to its component, each named after the system (``drop_tower``). Written with the standard library's ElementTree in the
namespaces and prefixes of SSP 1.0 (libcosim's SSP 1.0 reader goes by the prefixes); read back
and checked against the SSP 1.0 schemas by fmpy's SSP reader (``fmpy.ssp.ssd``, which bundles
them: no second library for what fmpy does).
"""
from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from .ports import RECOMMENDED_PORT
from .ports import port as port_named
from .scenario import Scenario

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
      "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)

#: the absorber's outputs a system user reads, declared as connectors beside the connected ones
ABSORBER_RESULTS = ("KE_mid_max", "t_KE_mid_max", "contact_force", "contact_force_max",
                    "t_contact_force_max", "energy_error")
FMU_TYPE = "application/x-fmu-sharedlibrary"
#: OMSimulator's fixed-step master: its name and the relative tolerance its schema requires
#: (OMSimulator's default, passed to fmi2SetupExperiment; the absorber runs at its own
#: ``tolerance`` parameter, which its parameter set states)
OMS_MASTER, OMS_RELATIVE_TOLERANCE = "oms-ma", 1e-4


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _number(value) -> str:
    return repr(float(value))  # the shortest text that reads back as the same double


class _Fmu:
    """What the SSD needs of one FMU: its variables' causality, type and unit, its units."""

    def __init__(self, path):
        from fmpy import read_model_description
        self.path = Path(path)
        md = read_model_description(str(path))
        self.variables = {v.name: v for v in md.modelVariables}
        self.units = {u.name: u for u in md.unitDefinitions}

    def variable(self, name):
        if name not in self.variables:
            raise ValueError(f"{self.path.name} has no variable {name!r}")
        return self.variables[name]


def _connector(parent, fmu: _Fmu, name: str):
    v = fmu.variable(name)
    kind = {"input": "input", "output": "output"}.get(v.causality, "parameter")
    c = ET.SubElement(parent, _q("ssd", "Connector"), name=name, kind=kind)
    attrs = {"unit": v.unit} if v.type == "Real" and v.unit else {}
    ET.SubElement(c, _q("ssc", v.type if v.type in ("Real", "Integer", "Boolean", "String")
                        else "Real"), attrs)


def _units(parent_tag, fmus, used):
    units = ET.Element(_q("ssd" if parent_tag == "ssd" else "ssv", "Units"))
    for name in sorted(used):
        unit = next((f.units[name] for f in fmus if name in f.units), None)
        u = ET.SubElement(units, _q("ssc", "Unit"), name=name)
        base = unit.baseUnit if unit is not None else None
        exps = {k: getattr(base, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
                if base is not None and getattr(base, k, 0)}
        ET.SubElement(u, _q("ssc", "BaseUnit"), {k: str(int(v)) for k, v in exps.items()})
    return units


def _parameter_set(name: str, fmu: _Fmu, reals: dict, integers: dict) -> bytes:
    root = ET.Element(_q("ssv", "ParameterSet"), version="1.0", name=name)
    params = ET.SubElement(root, _q("ssv", "Parameters"))
    used = set()
    for var, value in reals.items():
        v = fmu.variable(var)
        p = ET.SubElement(params, _q("ssv", "Parameter"), name=var)
        attrs = {"value": _number(value)}
        if v.unit:
            attrs["unit"] = v.unit
            used.add(v.unit)
        ET.SubElement(p, _q("ssv", "Real"), attrs)
    for var, value in integers.items():
        fmu.variable(var)
        p = ET.SubElement(params, _q("ssv", "Parameter"), name=var)
        ET.SubElement(p, _q("ssv", "Integer"), value=str(int(value)))
    if used:
        units = _units("ssv", [fmu], used)
        root.append(units)
    return _xml(root)


def _xml(root) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def system_structure(components: dict, connections, H: float, t_stop: float,
                     name: str = "drop_tower") -> tuple[bytes, dict]:
    """(SystemStructure.ssd, {resource path: bytes of its parameter set}) for ``components``
    {name: (FMU path, reals, integers, extra connectors)} joined by ``connections``
    [((from component, output), (to component, input))], run from 0 to t_stop at step H."""
    fmus = {c: _Fmu(path) for c, (path, *_) in components.items()}
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=name,
                      description=_description(t_stop))
    system = ET.SubElement(root, _q("ssd", "System"), name=name)
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    sets, used = {}, set()
    for cname, (path, reals, integers, extra) in components.items():
        fmu = fmus[cname]
        comp = ET.SubElement(elements, _q("ssd", "Component"), name=cname, type=FMU_TYPE,
                             source=f"resources/{Path(path).name}")
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        names = [x for (a, x), _ in connections if a == cname]
        names += [y for _, (b, y) in connections if b == cname]
        for var in dict.fromkeys(names + list(extra)):
            _connector(connectors, fmu, var)
            if fmu.variable(var).unit:
                used.add(fmu.variable(var).unit)
        if reals or integers:
            # every component's set carries the system's name: a tool that applies a
            # parameter set by name (ecos: init(parameter_set="drop_tower")) selects them all
            ssv = f"resources/{cname}.ssv"
            sets[ssv] = _parameter_set(name, fmu, reals, integers)
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            ET.SubElement(bindings, _q("ssd", "ParameterBinding"), source=ssv)
    conns = ET.SubElement(system, _q("ssd", "Connections"))
    for (a, x), (b, y) in connections:
        ET.SubElement(conns, _q("ssd", "Connection"), startElement=a, startConnector=x,
                      endElement=b, endConnector=y)
    _oms_master(system, H)
    root.append(_units("ssd", list(fmus.values()), used))
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0",
                               stopTime=_number(t_stop))
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type="com.opensimulationplatform")
    algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=_number(H))
    return _xml(root), sets


def _description(t_stop: float) -> str:
    """The package's own note on running it: OMSimulator (v3.0) takes an SSP package's start
    and stop time and tolerance from its command line, its defaults (stop at 1 s) where none
    is given, whatever the DefaultExperiment says; libcosim and the project's master read the
    DefaultExperiment."""
    return (f"Runs from 0 to {_number(t_stop)} s (DefaultExperiment), nothing to set. "
            "OMSimulator takes the stop time from its command line only (default 1 s): run "
            f"OMSimulator --stopTime={_number(t_stop)} PACKAGE.ssp")


def _oms_master(system, H: float) -> None:
    """OMSimulator's master on the system: it loads an SSP system only where the system names
    its master in OMSimulator's own annotation (else "[NewSystem] internal error"), and reads
    only the first ssc:Annotation there (this one is alone). Other tools skip an annotation
    type they do not know; libcosim's fixed step stays on the DefaultExperiment."""
    annotations = ET.SubElement(system, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type="org.openmodelica")
    info = ET.SubElement(ET.SubElement(annotation, _q("oms", "Annotations")),
                         _q("oms", "SimulationInformation"))
    ET.SubElement(info, _q("oms", "FixedStepMaster"), description=OMS_MASTER,
                  stepSize=_number(H), relativeTolerance=_number(OMS_RELATIVE_TOLERANCE))


def drop_tower_components(sc: Scenario, absorber_fmu, carriage_fmu, port_name: str) -> tuple:
    """(components, connections) of the drop tower: ports.Port's recipe as SSP components."""
    p = port_named(port_name)
    carriage = (carriage_fmu, p.carriage_start(sc), {}, ())
    return {"absorber": _absorber(sc, absorber_fmu, p), "carriage": carriage}, list(p.connections)


def _absorber(sc: Scenario, fmu, p) -> tuple:
    """The absorber as a component: its FMU, the port's values for the scenario, its results."""
    return fmu, p.absorber_values(sc), p.absorber_integers(sc), ABSORBER_RESULTS


def write_package(out, components: dict, connections, H: float, t_stop: float,
                  name: str = "drop_tower") -> Path:
    """Write the .ssp ``out`` (a zip: SystemStructure.ssd, resources/ with the FMUs and the
    parameter sets) and check it against the SSP 1.0 schemas (read_ssp)."""
    out = Path(out)
    if out.suffix != ".ssp":
        raise ValueError(f"{out} is invalid: an SSP package's name ends in .ssp")
    ssd, sets = system_structure(components, connections, H, t_stop, name)
    out.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for cname, (path, *_) in components.items():
            z.write(path, f"resources/{Path(path).name}")
        for res, data in sets.items():
            z.writestr(res, data)
    read_ssp(out)  # the schemas, and that it reads back
    return out


def write_ssp(out, sc: Scenario | None = None, port_name: str = RECOMMENDED_PORT,
              H: float | None = None, fmus: tuple | None = None, n_layers: int = 100,
              partner: str | Path | None = None, partner_connections=None,
              self_contained: bool = False) -> Path:
    """The drop tower as an SSP package at ``out`` (FMUs built for it unless ``fmus`` =
    (absorber, carriage) are given); with ``partner`` (an FMU) and ``partner_connections``
    [("component.variable", "component.variable")], the absorber in a user's own system
    instead: the absorber (the port's build) with the scenario's impact and drive start
    values, the partner with its own defaults, joined as given.  ``self_contained``: the
    FMUs built here carry the Python they run on (build(..., self_contained=True)), so that
    an SSP tool on a machine without Python runs the package (given ``fmus`` and the
    ``partner`` go in as they are)."""
    from .fmus import build_absorber, build_carriage
    sc = sc or Scenario(n_layers=n_layers)
    H = port_named(port_name).recommended_step if H is None else float(H)
    if not (math.isfinite(H) and 0 < H < sc.t_stop):
        raise ValueError(f"communication step H = {H!r} is invalid: must be in (0, t_stop)")
    with tempfile.TemporaryDirectory(prefix="ssp_fmus_") as tmp:
        if partner is None:
            absorber, carriage = fmus or (
                build_absorber(tmp, sc.n_layers, port_name, self_contained=self_contained),
                build_carriage(tmp, port_name, self_contained=self_contained))
            components, connections = drop_tower_components(sc, absorber, carriage, port_name)
            return write_package(out, components, connections, H, sc.t_stop)
        absorber = fmus[0] if fmus else build_absorber(tmp, sc.n_layers, port_name,
                                                       self_contained=self_contained)
        components = {"absorber": _absorber(sc, absorber, port_named(port_name)),
                      "partner": (Path(partner), {}, {}, ())}
        return write_package(out, components, parse_connections(partner_connections or []),
                             H, sc.t_stop, name="absorber_system")


def parse_connections(specs) -> list:
    """["a.x=b.y", ...] or [("a.x", "b.y"), ...] as [((a, x), (b, y)), ...]."""
    out = []
    for spec in specs:
        src, dst = spec.split("=", 1) if isinstance(spec, str) else spec
        pair = []
        for end in (src, dst):
            comp, _, var = end.strip().partition(".")
            if not comp or not var:
                raise ValueError(f"connection {spec!r} is invalid: give COMPONENT.OUTPUT="
                                 "COMPONENT.INPUT, e.g. partner.y=absorber.y_drive")
            pair.append((comp, var))
        out.append(tuple(pair))
    return out


def read_ssp(path) -> dict:
    """What a master needs from an SSP package, checked against the SSP 1.0 schemas (fmpy's
    reader): {"components": {name: {"source", "reals", "integers"}}, "connections":
    [((a, x), (b, y))], "start", "stop", "step"} (the step from libcosim's fixed-step
    annotation, None without one). ValueError naming what is wrong."""
    from fmpy.ssp.ssd import find_components, read_ssd
    path = Path(path)
    try:
        ssd = read_ssd(str(path), validate=True)
    except Exception as exc:
        raise ValueError(f"{path} is not a valid SSP 1.0 package: {exc}") from None
    components = {}
    for comp in find_components(ssd.system):
        reals, integers = {}, {}
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    (integers if p.type == "Integer" else reals)[p.name] = (
                        int(p.value) if p.type == "Integer" else float(p.value))
        components[comp.name] = {"source": comp.source, "reals": reals, "integers": integers}
    connections = [((c.startElement, c.startConnector), (c.endElement, c.endConnector))
                   for c in ssd.system.connections]
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        missing = [c["source"] for c in components.values() if c["source"] not in z.namelist()]
    if missing:
        raise ValueError(f"{path} lacks the FMUs its components name: {missing}")
    defined = {u.get("name") for u in root.findall("ssd:Units/ssc:Unit", NS)}
    used = {r.get("unit") for r in root.findall(".//ssd:Connector/ssc:Real", NS) if r.get("unit")}
    if used - defined:
        raise ValueError(f"{path}: the connectors' units {sorted(used - defined)} are not "
                         "defined in the SystemStructureDescription's Units")
    experiment = root.find("ssd:DefaultExperiment", NS)
    step = None
    if experiment is not None:
        algo = experiment.find(".//osp:FixedStepAlgorithm", NS)
        step = float(algo.get("baseStepSize")) if algo is not None else None
    _check_oms_step(path, root, step)
    return {"components": components, "connections": connections,
            "start": float(experiment.get("startTime", 0.0)) if experiment is not None else 0.0,
            "stop": (float(experiment.get("stopTime")) if experiment is not None
                     and experiment.get("stopTime") else None),
            "step": step}


def _check_oms_step(path, root, step) -> None:
    """ValueError where OMSimulator's fixed step (the system's org.openmodelica annotation)
    differs from libcosim's: the tools would run the package at two steps."""
    master = root.find("ssd:System/ssd:Annotations/ssc:Annotation/oms:Annotations/"
                       "oms:SimulationInformation/oms:FixedStepMaster", NS)
    if master is None or step is None:
        return
    oms_step = float(master.get("stepSize", "nan"))
    if oms_step != step:
        raise ValueError(f"{path}: OMSimulator's FixedStepMaster stepSize = {oms_step!r} s "
                         f"differs from libcosim's baseStepSize = {step!r} s: give both the "
                         "same step")


def scenario_of(ssp: dict, port_name: str | None = None) -> tuple[Scenario, str]:
    """The Scenario and port a drop-tower package describes (read_ssp's dict): its connections
    must be one port's, its parameter values that port's recipe for one Scenario."""
    comps = ssp["components"]
    if set(comps) != {"absorber", "carriage"}:
        raise ValueError(f"the package's components are {sorted(comps)}: the project's master "
                         "runs the drop tower (absorber and carriage); run another system in "
                         "any SSP tool, e.g. libcosim")
    conns = set(ssp["connections"])
    names = [p for p in ("kinematic", "force") if set(port_named(p).connections) == conns]
    if not names:
        raise ValueError("the package's connections are not one coupling port's "
                         "(harness/cosim/ports.py)")
    name = names[0]
    a, c = comps["absorber"]["reals"], comps["carriage"]["reals"]
    needed = {"absorber": ("M", "V") + (("k_drive", "c_drive") if name == "kinematic" else ()),
              "carriage": ("Mc", "g") + (("k_s", "c_s") if name == "force" else ())}
    for comp, keys in needed.items():
        lacking = [k for k in keys if k not in comps[comp]["reals"]]
        if lacking:
            raise ValueError(f"the {comp}'s parameter set lacks {lacking}: the package does not "
                             "state the scenario (is its ParameterBinding missing?)")
    material = "bistable" if comps["absorber"]["integers"].get("material", 0) == 0 else "linear"
    kw = {"M": a["M"], "V": a["V"], "eta": a.get("eta", 0.0), "Mc": c["Mc"], "g": c["g"],
          "rtol": a.get("tolerance", 1e-12), "material": material}
    if name == "kinematic":
        kw.update(k_s=a["k_drive"], c_s=a["c_drive"])
    else:
        kw.update(k_s=c["k_s"], c_s=c["c_s"])
    if ssp["stop"] is not None:
        kw["t_stop"] = ssp["stop"]
    sc = Scenario(**kw)
    p = port_named(name)
    expected = p.absorber_values(sc)
    differ = [k for k, v in expected.items() if k in a and a[k] != v]
    if differ:
        raise ValueError(f"the absorber's start values {differ} are not the {name} port's "
                         "recipe for one scenario (harness/cosim/ports.py)")
    return sc, name


def run_in_project_master(path, method: str | None = None) -> dict:
    """Run a drop-tower package in the project's master on fmpy (master.CoSimulation) as it
    stands: its FMUs, its scenario (scenario_of), its step; the result of CoSimulation.run."""
    from .master import DEFAULT_METHOD, CoSimulation
    ssp = read_ssp(path)
    sc, _ = scenario_of(ssp)
    if ssp["step"] is None:
        raise ValueError(f"{path} names no fixed step (DefaultExperiment's annotation "
                         "com.opensimulationplatform FixedStepAlgorithm baseStepSize)")
    with tempfile.TemporaryDirectory(prefix="ssp_") as tmp:
        with zipfile.ZipFile(path) as z:
            fmus = {}
            for name in ("absorber", "carriage"):
                source = ssp["components"][name]["source"]
                z.extract(source, tmp)
                fmus[name] = Path(tmp) / source
        cosim = CoSimulation(fmus["absorber"], fmus["carriage"])  # extracts both
    return cosim.run(sc, ssp["step"], method or DEFAULT_METHOD)
