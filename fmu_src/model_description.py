"""What pythonfmu 0.7 leaves out of a slave's modelDescription.xml: the units of its Real
variables and their UnitDefinitions, InitialUnknowns, and the outputs' dependencies; and what
it gets wrong: it writes Real start values with 16 significant digits (``f"{v:.16g}"``), which
does not round-trip (M = 0.18778984820510486 became "0.1877898482051049"), so a master that
sets the declared start values ran another impact.

Shared by this project's FMUs (each bundles this file beside fmu_base.py, whose
SlaveBase.to_xml calls ``complete``; SlaveBase.add_real refuses a unit UNITS lacks).
"""
from xml.etree.ElementTree import SubElement

#: FMI UnitDefinitions: unit name -> SI base-unit exponents.  A model's modelDescription lists
#: the ones its variables use, in this order.
UNITS = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "N/m": {"kg": 1, "s": -2}, "N/m2": {"kg": 1, "m": -1, "s": -2},
    # kg m^-1/2 s^-2 has a fractional exponent, which BaseUnit (integers) cannot express
    "N/m3": {"kg": 1, "m": -2, "s": -2}, "N/m1.5": {},
    "N.s/m": {"kg": 1, "s": -1}, "1": {},
    "N/s": {"kg": 1, "m": 1, "s": -3},  # dF_drive, the kinematic port's force rate
}


def complete(root, units, direct_feedthrough, real_starts=None):
    """Add to pythonfmu's modelDescription ``root`` (an Element, changed in place and
    returned) the units (``units``: variable name -> unit of UNITS), the UnitDefinitions they
    use, InitialUnknowns and the outputs' dependencies (none, or ``direct_feedthrough``:
    output -> the inputs it reads directly); and write the Real start values
    ``real_starts`` (variable name -> float) with ``repr``, the shortest text that reads back
    as the same double."""
    real_starts = real_starts or {}
    used = set(units.values())
    definitions = SubElement(root, "UnitDefinitions")
    for name, exps in UNITS.items():
        if name in used:
            unit = SubElement(definitions, "Unit", {"name": name})
            if exps:
                SubElement(unit, "BaseUnit", {k: str(v) for k, v in exps.items()})
    # FMI 2.0 fixes the order of the children of fmiModelDescription
    root.remove(definitions)
    root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
    index, initial_unknowns = {}, []
    for i, sv in enumerate(root.find("ModelVariables"), start=1):
        index[sv.get("name")] = i
        real = sv.find("Real")
        if real is not None and sv.get("name") in units:
            real.set("unit", units[sv.get("name")])
        if real is not None and real.get("start") is not None and sv.get("name") in real_starts:
            real.set("start", repr(float(real_starts[sv.get("name")])))
        causality, initial = sv.get("causality"), sv.get("initial")
        if causality == "calculatedParameter" or (
                causality == "output" and initial in (None, "approx", "calculated")):
            initial_unknowns.append(i)
    name_of = {str(i): name for name, i in index.items()}
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs")
    for unknown in ([] if outputs is None else outputs):
        deps = " ".join(str(index[d]) for d in direct_feedthrough.get(
            name_of[unknown.get("index")], ()))
        unknown.set("dependencies", deps)  # "": on the state only, not directly on inputs
        if deps:
            unknown.set("dependenciesKind", " ".join("dependent" for _ in deps.split()))
    node = SubElement(structure, "InitialUnknowns")  # no dependencies: on every known
    for i in initial_unknowns:
        SubElement(node, "Unknown", {"index": str(i)})
    return root
