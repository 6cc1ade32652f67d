"""SSP round trip: a system written as .ssp and read back is the same system and runs the same."""

from __future__ import annotations

import zipfile
from xml.etree import ElementTree as ET

import pytest

from orchestrator.errors import SspError
from orchestrator.master import SimulationOptions, System, simulate
from orchestrator.ssp import NS, read_ssp, write_ssp

from test_master import test_fmus  # noqa: F401  (session fixture)

pytestmark = pytest.mark.integration


def loop_system(fmus) -> System:
    system = System()
    system.add_component("source", fmus["source"], parameters={"offset": 0.5, "n0": 2, "enabled": False,
                                                               "label": "a b"})
    system.add_component("gain", fmus["gain"], parameters={"k": 2.5})
    system.add_component("gain2", fmus["gain"], parameters={"k": -1.0})
    system.connect("source.y", "gain.u")
    system.connect("source.n", "gain2.u", convert=True)
    system.connect("gain.yi", "gain2.ui")
    return system


@pytest.mark.parametrize("inline", [False, True])
def test_roundtrip(test_fmus, tmp_path, inline):  # noqa: F811
    system = loop_system(test_fmus)
    opts = SimulationOptions(stop_time=1.0, step=0.1, algorithm="gauss-seidel", order=("source", "gain", "gain2"))
    path = write_ssp(system, tmp_path / "sys.ssp", opts, inline=inline)
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert {"SystemStructure.ssd", "resources/OtSource.fmu", "resources/OtGain.fmu"} <= names
    assert ("resources/source.ssv" in names) != inline
    assert root.get("version") == "1.0"
    comp = root.find("ssd:System/ssd:Elements/ssd:Component[@name='source']", NS)
    assert comp.get("type") == "application/x-fmu-sharedlibrary"
    y = comp.find("ssd:Connectors/ssd:Connector[@name='y']", NS)
    assert y.get("kind") == "output" and y.find("ssc:Real", NS).get("unit") == "s"
    assert comp.find("ssd:Connectors/ssd:Connector[@name='label']", NS).get("kind") == "parameter"
    de = root.find("ssd:DefaultExperiment", NS)
    assert (de.get("startTime"), de.get("stopTime")) == ("0.0", "1.0")
    assert de.find(".//osp:FixedStepAlgorithm", NS).get("baseStepSize") == "0.1"

    back = read_ssp(path, tmp_path / "x")
    assert list(back.system.components) == list(system.components)
    for name, c in system.components.items():
        assert back.system.components[name].parameters == c.parameters
    assert back.system.connections == system.connections
    assert back.options == opts
    a = simulate(system, opts)
    b = simulate(back.system, back.options)
    assert a.data.tobytes() == b.data.tobytes()


def test_not_an_ssp(tmp_path):
    bad = tmp_path / "bad.ssp"
    bad.write_text("nope")
    with pytest.raises(SspError, match=r"bad.ssp is not an SSP file \(not a zip archive\)"):
        read_ssp(bad)


def _edited(path, tmp_path, old: str, new: str, name: str):
    """A copy of the SSP at ``path`` with ``old`` replaced by ``new`` in its SystemStructure.ssd."""
    out = tmp_path / name
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == "SystemStructure.ssd":
                text = data.decode()
                assert old in text
                data = text.replace(old, new, 1).encode()
            dst.writestr(item, data)
    return out


def test_a_connector_that_contradicts_the_fmu_is_refused(test_fmus, tmp_path):  # noqa: F811
    """A declared connector another tool (or a hand) got wrong: not the FMU's name, kind or type. Read
    silently, the file said one thing and the run did another."""
    path = write_ssp(loop_system(test_fmus), tmp_path / "sys.ssp", SimulationOptions(stop_time=1.0, step=0.1))
    for old, new, message in (
            ('<ssd:Connector name="k" kind="parameter"', '<ssd:Connector name="kk" kind="parameter"',
             r"component 'gain' declares connector 'kk', which its FMU resources/OtGain.fmu does not have; did you "
             r"mean k"),
            ('<ssd:Connector name="k" kind="parameter"', '<ssd:Connector name="k" kind="output"',
             r"declares connector 'k' as output, but its FMU resources/OtGain.fmu has it as parameter"),
            ('<ssd:Connector name="y" kind="output">\n            <ssc:Real',
             '<ssd:Connector name="y" kind="output">\n            <ssc:String',
             r"declares connector 'y' as String, but its FMU .* has it as Real")):
        with pytest.raises(SspError, match=message):
            read_ssp(_edited(path, tmp_path, old, new, "edited.ssp"), tmp_path / "x")
    assert list(read_ssp(path, tmp_path / "y").system.components) == ["source", "gain", "gain2"]


def test_read_and_write_name_a_wrong_argument(tmp_path):
    """read_ssp(None) was "expected str, bytes or os.PathLike object, not NoneType", write_ssp(None, path)
    "'NoneType' object has no attribute 'check'"."""
    with pytest.raises(SspError, match=r"read_ssp needs an SSP file's or folder's path \(str or Path\), not NoneType"):
        read_ssp(None)
    with pytest.raises(TypeError, match=r"write_ssp needs a System, not NoneType"):
        write_ssp(None, tmp_path / "x.ssp")
    with pytest.raises(SspError, match=r"write_ssp needs the SSP file's path \(str or Path\), not int"):
        write_ssp(System(), 42)
    assert list(tmp_path.iterdir()) == []
