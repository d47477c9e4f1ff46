"""The FMI 3.0 modelDescription of a slave, written from its FMI 2.0 one (fmu3_base.Fmi3Face).

The FMI 2.0 modelDescription (pythonfmu 0.7's, completed by model_description.py: units,
UnitDefinitions, start values that round-trip, InitialUnknowns, output dependencies) is the
one declaration of the variables; this module rewrites it in FMI 3.0's schema: ScalarVariable
+ Real / Integer -> Float64 / Int32 (N: a UInt64 structural parameter), the per-layer
elements as one array with a Dimension that refers to N, ``time`` as the independent
variable, ModelStructure's Output / InitialUnknown by value reference.  Bundled beside
fmu_base.py (build time only: pythonfmu3's builder calls to_xml).
"""
import copy
from xml.etree.ElementTree import Element, SubElement

#: the CoSimulation capabilities of the FMI 3.0 build (what fmu3_base and the shim implement)
CO_SIMULATION = {
    "needsExecutionTool": "true", "canBeInstantiatedOnlyOncePerProcess": "false",
    "canGetAndSetFMUState": "true", "canSerializeFMUState": "true",
    "canHandleVariableCommunicationStepSize": "true", "hasEventMode": "false",
    "providesIntermediateUpdate": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
}


def fmi3_model_description(root2, variables, starts):
    """The FMI 3.0 fmiModelDescription Element for the FMI 2.0 one ``root2`` and the FMI 3.0
    variables of the same slave (fmu3_base.fmi3_variables); ``starts``: value reference ->
    start value of the structural parameters (N)."""
    from pythonfmu3 import __version__ as pythonfmu3_version
    attrs = {k: v for k, v in root2.attrib.items() if k not in ("guid", "fmiVersion",
                                                                   "numberOfEventIndicators")}
    attrs.update(fmiVersion="3.0", instantiationToken=root2.get("guid"),
                 variableNamingConvention="structured",
                 generationTool=f"PythonFMU3 {pythonfmu3_version} ({attrs.get('generationTool')} "
                                "slave behind fmu3_base.py)")
    root = Element("fmiModelDescription", attrs)
    SubElement(root, "CoSimulation", {
        "modelIdentifier": root2.find("CoSimulation").get("modelIdentifier"), **CO_SIMULATION})
    for tag in ("UnitDefinitions", "LogCategories", "DefaultExperiment"):
        element = root2.find(tag)
        if element is not None:
            element = copy.deepcopy(element)
            for category in element.iter("Category"):  # FMI 3.0's status names
                category.set("description", category.get("description", "").replace("fmi2", "fmi3"))
            root.append(element)
    scalars = {int(sv.get("valueReference")): sv for sv in root2.find("ModelVariables")}
    index2 = {i: int(sv.get("valueReference"))
              for i, sv in enumerate(root2.find("ModelVariables"), start=1)}
    vr3_of = {vr2: v.vr for v in variables for vr2 in v.vrs2}
    n_ref = next((v.vr for v in variables if v.causality == "structuralParameter"), None)
    model_variables = SubElement(root, "ModelVariables")
    for v in variables:
        model_variables.append(_variable(v, scalars, starts, n_ref))
    structure = SubElement(root, "ModelStructure")
    structure2 = root2.find("ModelStructure")
    for unknown in _children(structure2, "Outputs"):
        vr3 = vr3_of[index2[int(unknown.get("index"))]]
        deps = sorted({vr3_of[index2[int(i)]] for i in unknown.get("dependencies", "").split()})
        attrib = {"valueReference": str(vr3), "dependencies": " ".join(map(str, deps))}
        if deps:
            attrib["dependenciesKind"] = " ".join("dependent" for _ in deps)
        if not any(o.get("valueReference") == str(vr3) for o in structure.iter("Output")):
            SubElement(structure, "Output", attrib)
    seen = set()
    for unknown in _children(structure2, "InitialUnknowns"):
        var = variables[vr3_of[index2[int(unknown.get("index"))]]]
        if var.causality != "structuralParameter" and var.vr not in seen:
            seen.add(var.vr)
            SubElement(structure, "InitialUnknown", {"valueReference": str(var.vr)})
    return root


def _variable(v, scalars, starts, n_ref):
    """The FMI 3.0 element of the variable ``v``."""
    attrib = {"name": v.name, "valueReference": str(v.vr)}
    if v.description:  # FMI 3.0's name of the call that gives the tolerance
        attrib["description"] = v.description.replace("fmi2SetupExperiment",
                                                      "fmi3EnterInitializationMode")
    attrib["causality"] = v.causality
    attrib["variability"] = v.variability
    inner = scalars[v.vrs2[0]][0] if v.vrs2 else None
    sv = scalars[v.vrs2[0]] if v.vrs2 else None
    if sv is not None and sv.get("initial") and not v.array and v.causality != "structuralParameter":
        attrib["initial"] = sv.get("initial")
    if inner is not None and inner.get("unit"):
        attrib["unit"] = inner.get("unit")
    if v.causality == "structuralParameter":
        attrib["start"] = str(starts[v.vr])
    elif inner is not None and inner.get("start") is not None and not v.array:
        attrib["start"] = inner.get("start")
    element = Element(v.type, attrib)
    if v.array:
        SubElement(element, "Dimension", {"valueReference": str(n_ref)})
    return element


def _children(element, tag):
    """The children of ``element``'s child ``tag`` (none where it has no such child)."""
    child = element.find(tag)
    return [] if child is None else list(child)
