"""Archives handled safely: member names, links, sizes, entity-laden XML, sources outside an SSP,
and no temporary folder left behind."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from orchestrator.archives import ArchiveError, ArchiveLimits, check_archive, parse_xml, safe_extract
from orchestrator.errors import FmuLoadError, SspError

REF = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference-fmus"


def _zip(path: Path, members: dict, link: str | None = None) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
        if link:
            info = zipfile.ZipInfo(link)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            z.writestr(info, "/etc/passwd")
    return path


@pytest.mark.parametrize("name, why", [
    ("../evil.txt", "a '..' part"), ("a/../../evil.txt", "a '..' part"), ("/etc/evil", "an absolute path"),
    ("C:/evil", "an absolute path"), ("a\\..\\evil", "a backslash"),
])
def test_unsafe_member_names_are_refused(tmp_path, name, why):
    archive = _zip(tmp_path / "x.zip", {"ok.txt": "fine", name: "bad"})
    with pytest.raises(ArchiveError, match=f"member {name!r}".replace("\\", "\\\\").replace("(", r"\(") + f".*{why}"):
        safe_extract(archive, tmp_path / "out")
    assert not (tmp_path / "evil.txt").exists()


def test_a_link_member_is_refused(tmp_path):
    archive = _zip(tmp_path / "x.zip", {"ok.txt": "fine"}, link="resources/passwd")
    with pytest.raises(ArchiveError, match="symbolic link"):
        safe_extract(archive, tmp_path / "out")


def test_a_zip_bomb_is_refused_before_anything_is_written(tmp_path):
    archive = _zip(tmp_path / "bomb.zip", {"zeros.bin": b"\0" * (64 * 1024 * 1024)})
    assert archive.stat().st_size < 200_000
    with pytest.raises(ArchiveError, match="compressed .* to 1, over the limit of 200"):
        safe_extract(archive, tmp_path / "out")
    with pytest.raises(ArchiveError, match="expands to more than 16 MiB"):
        check_archive(archive, ArchiveLimits(max_total_bytes=16 * 2**20, max_ratio=1e9))
    assert not (tmp_path / "out" / "zeros.bin").exists()


def test_the_limits_can_be_raised(tmp_path, monkeypatch):
    archive = _zip(tmp_path / "bomb.zip", {"zeros.bin": b"\0" * (8 * 1024 * 1024)})
    monkeypatch.setenv("AIRBEARING_MAX_RATIO", "1e6")
    safe_extract(archive, tmp_path / "out")
    assert (tmp_path / "out" / "zeros.bin").stat().st_size == 8 * 1024 * 1024
    monkeypatch.setenv("AIRBEARING_MAX_RATIO", "lots")
    with pytest.raises(ArchiveError, match="AIRBEARING_MAX_RATIO='lots' is not a number"):
        ArchiveLimits.from_environment()


BILLION_LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">]>
<fmiModelDescription fmiVersion="2.0" modelName="&lol2;"/>"""
EXTERNAL = b"""<?xml version="1.0"?>
<!DOCTYPE x [<!ENTITY ext SYSTEM "file:///etc/passwd">]>
<fmiModelDescription fmiVersion="2.0" modelName="&ext;"/>"""


@pytest.mark.parametrize("xml", [BILLION_LAUGHS, EXTERNAL])
def test_entity_laden_model_descriptions_are_refused(tmp_path, xml):
    from orchestrator.master import System

    fmu = _zip(tmp_path / "evil.fmu", {"modelDescription.xml": xml})
    with pytest.raises(FmuLoadError, match=r"component 'x': the model description of .*evil.fmu: refused: the XML "
                                           r"declares a DTD or entities"):
        System().add_component("x", fmu)
    with pytest.raises(ArchiveError, match="DTD or entities"):
        parse_xml(xml, "x")


def _ssp_with(tmp_path: Path, source: str, ssd_extra: bytes = b"") -> Path:
    ssd = f"""<?xml version="1.0"?>{ssd_extra.decode()}
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0"
 name="s"><ssd:System name="s"><ssd:Elements>
<ssd:Component name="d" type="application/x-fmu-sharedlibrary" source="{source}"/>
</ssd:Elements></ssd:System></ssd:SystemStructureDescription>""".encode()
    members = {"SystemStructure.ssd": ssd}
    if REF.is_dir():
        members["resources/Dahlquist.fmu"] = (REF / "Dahlquist.fmu").read_bytes()
    return _zip(tmp_path / "s.ssp", members)


@pytest.mark.parametrize("source", ["../../outside/X.fmu", "/tmp/X.fmu", "resources/missing.fmu"])
def test_ssp_sources_outside_the_archive_are_refused(tmp_path, source):
    from orchestrator.ssp import check_ssp_sources, read_ssp

    outside = tmp_path.parent / "outside"
    outside.mkdir(exist_ok=True)
    ssp = _ssp_with(tmp_path, source)
    with pytest.raises(SspError, match="not a file inside the SSP"):
        check_ssp_sources(ssp)
    with pytest.raises((SspError, FmuLoadError), match=r"outside the SSP|does not exist|which is not in the archive"):
        read_ssp(ssp, tmp_path / "x")


def test_an_ssd_with_entities_is_refused(tmp_path):
    from orchestrator.ssp import read_ssp

    ssp = _ssp_with(tmp_path, "resources/Dahlquist.fmu", b'<!DOCTYPE x [<!ENTITY a "b">]>')
    with pytest.raises(SspError, match="SystemStructure.ssd: refused: the XML declares a DTD or entities"):
        read_ssp(ssp, tmp_path / "x")


@pytest.mark.skipif(not REF.is_dir(), reason=f"the Reference FMUs are not at {REF}")
def test_no_temporary_folder_is_left_behind(tmp_path):
    """A run from an SSP, a run that fails and a process stopped by SIGTERM leave TMPDIR as it was."""
    from orchestrator.master import SimulationOptions, System
    from orchestrator.ssp import write_ssp

    system = System()
    system.add_component("d", REF / "Dahlquist.fmu")
    ssp = write_ssp(system, tmp_path / "d.ssp", SimulationOptions(stop_time=1.0, step=0.1))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    code = ("import sys; from orchestrator.cli import main; "
            f"sys.exit(main(['simulate', {str(ssp)!r}, '--out', {str(tmp_path / 'out')!r}, '--no-plots']))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert list(tmp.iterdir()) == []
    bad = ("import sys; from orchestrator.cli import main; "
           f"sys.exit(main(['simulate', {str(ssp)!r}, '--stop-time', '0.15', '--out', {str(tmp_path / 'o2')!r}]))")
    proc = subprocess.run([sys.executable, "-c", bad], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "airbearing: error:" in proc.stderr
    assert list(tmp.iterdir()) == []


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stopped_run_keeps_its_rows_and_says_so(built_fmus, fmu_dir, tmp_path, sig, code):
    """Ctrl-C or SIGTERM during a run: it stops at the next step, every row so far is on disk, the summary
    says it was interrupted, no temporary folder is left, and no FMU is blamed."""
    import json
    import signal
    import time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    env = dict(os.environ, TMPDIR=str(tmp))
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "simulate", "--stop-time", "3000",
                             "--out", str(out), "--no-plots", "--fmu-dir", str(fmu_dir)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not ((out / "results.csv").exists()
                                              and (out / "results.csv").stat().st_size > 50_000):
            time.sleep(0.2)
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == code, stderr
    assert "stopped by" in stderr and "fmi2" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    from orchestrator.results import read_csv

    rows = read_csv(out / "results.csv")
    assert 10 < len(rows["time"]) < 60001
    # the summary says how far the run got: the rows on disk and the last of their times
    assert summary["rows"] == len(rows["time"]) and summary["last_time_s"] == rows["time"][-1]
    assert list(tmp.iterdir()) == []


def test_two_runs_into_one_folder_the_second_is_refused(built_fmus, fmu_dir, tmp_path):
    """Two simulate commands at once with the same --out: one runs, the other is refused in one line;
    the folder holds one run whole."""
    import time

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator.cli", "simulate", "--stop-time", "600", "--out", str(out), "--no-plots",
           "--fmu-dir", str(fmu_dir)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not (out / "results.csv").exists():
            time.sleep(0.05)
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        first_out, first_err = first.communicate(timeout=180)
    finally:
        first.kill()
    assert first.returncode == 0, first_err
    assert second.returncode == 1
    assert second.stderr.startswith("airbearing: error: output folder") and "is in use by another run (pid" in \
        second.stderr
    from orchestrator.results import read_csv

    rows = read_csv(out / "results.csv")
    assert len(rows["time"]) == 12001 and (rows["time"][1:] > rows["time"][:-1]).all()
