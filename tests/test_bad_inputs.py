"""Bad input, as a careless or hostile user gives it, across the subcommands.

Each case is a command line and what must come of it: the exit status (1 for a bad
input or a failed run, 2 for a malformed command line) and the one line the user reads.
No Python traceback reaches the user for any of them. The families: scenario files,
command-line values, ``--set`` values, output folders, FMU and SSP files, regression
cases and baselines, and files that are not what they claim to be.
"""

from __future__ import annotations

import gzip
import json
import os
import re
import zipfile
from pathlib import Path
from typing import Optional

import pytest

from orchestrator.cli import main

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "orchestrator" / "scenarios"


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _recording_in_degrees(path: Path) -> Path:
    """A synthetic recording (still start) whose gyro columns were written in deg/s instead of rad/s."""
    import dataclasses

    import numpy as np
    from synthetic_recording import synthesize_recording

    from fmus.player.recording import write_recording_csv

    rec = synthesize_recording(duration_s=4.0, still_s=3.0, seed=7)
    return write_recording_csv(path, dataclasses.replace(rec, gyro=np.degrees(rec.gyro)))


def _write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _transposed_mat(path: Path) -> Path:
    """A BROAD-like .mat whose sensor arrays are 3 x n (another tool's export, transposed)."""
    from scipy.io import savemat

    n = 50
    import numpy as np

    savemat(path, {"imu_gyr": np.zeros((3, n)), "imu_acc": np.zeros((3, n)), "imu_mag": np.zeros((3, n)),
                   "opt_quat": np.zeros((4, n)), "movement": np.zeros(n), "sampling_rate": 100.0})
    return path


def _recording_variant(path: Path, change) -> Path:
    """The shipped example recording with its text changed by ``change(text)`` (another tool's way of writing it)."""
    return _write(path, change((ROOT / "orchestrator" / "recordings" / "example.csv").read_text()))


def _clock_in_ms(text: str) -> str:
    """The example recording's time column in milliseconds, its header not saying so."""
    head, sep, body = text.partition("\ntime,")
    first, _, rows = body.partition("\n")
    rows = [f"{float(r.split(',', 1)[0]) * 1000.0!r},{r.split(',', 1)[1]}" for r in rows.splitlines() if r]
    return head + sep + first + "\n" + "\n".join(rows) + "\n"


def _zip(path: Path, members: dict) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _unclosed_parquet(folder: Path) -> Path:
    """A results folder whose results.parquet lost its footer (its run was killed before closing it)."""
    from orchestrator.results import ParquetWriter

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "results.parquet"
    with ParquetWriter(path, ["time", "x.y"]) as writer:
        writer.write_rows([[0.0, 1.0], [0.05, 2.0]])
    data = path.read_bytes()
    path.write_bytes(data[:-12])  # the footer's length and magic gone, as after SIGKILL
    return path


def _ssd(elements: str = "", connections: str = "", experiment: str = "") -> dict:
    """An SSP's members: a SystemStructure.ssd holding these elements, connections and default experiment."""
    return {"SystemStructure.ssd":
            '<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
            f'version="1.0" name="s"><ssd:System name="s"><ssd:Elements>{elements}</ssd:Elements>'
            f'<ssd:Connections>{connections}</ssd:Connections></ssd:System>{experiment}'
            '</ssd:SystemStructureDescription>'}


def _loop_results(folder: Path, rows: str = "0.0,{v}\n0.05,{v}\n", value: str = "0.1",
                  summary: Optional[str] = None) -> Path:
    """A results folder with the columns the analysis needs, every value ``value``; ``summary.json`` as given."""
    from orchestrator.analysis import REQUIRED_COLUMNS

    values = ",".join([value] * len(REQUIRED_COLUMNS))
    _write(folder / "results.csv", "time," + ",".join(REQUIRED_COLUMNS) + "\n" + rows.format(v=values))
    if summary is not None:
        _write(folder / "summary.json", summary)
    return folder


def _zero_quaternions(text: str) -> str:
    """The example recording with every reference quaternion written as 0, 0, 0, 0."""
    head, sep, body = text.partition("\ntime,")
    first, _, rows = body.partition("\n")
    names = ("time," + first).split(",")
    cols = [names.index(c) for c in ("q_ref_w", "q_ref_x", "q_ref_y", "q_ref_z")]
    out = []
    for row in rows.splitlines():
        cells = row.split(",")
        for j in cols:
            cells[j] = "0"
        out.append(",".join(cells))
    return head + sep + first + "\n" + "\n".join(out) + "\n"


def _copy_reference_fmu(name: str, dest: Path) -> Path:
    """One of the Modelica Reference FMUs (FMUs we did not write), or skip when they are not at hand."""
    import shutil

    src = ROOT.parent / "shared" / "data" / "reference-fmus" / name
    if not src.is_file():
        pytest.skip(f"{src} is not here")
    return Path(shutil.copy(src, dest))


def _two_runs(t: Path, b_rows: str) -> None:
    _write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n0.05,2.0\n0.1,3.0\n")
    _write(t / "b" / "results.csv", "time,x.y\n" + b_rows)


# (id, argv with {tmp} and {fmus} placeholders, setup(tmp) or None, exit status, regex of the message)
CASES = [
    # -- scenario files ------------------------------------------------------------------------------
    ("scenario-missing", ["simulate", "{tmp}/nope.toml"], None, 1, r"scenario file .*nope.toml does not exist"),
    ("scenario-is-a-folder", ["simulate", "{tmp}"], None, 1, r"is a folder, not a file"),
    ("scenario-bad-toml", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "stop_time = = 3"), 1,
     r"is not valid TOML"),
    ("scenario-binary", ["simulate", "{tmp}/s.toml"], lambda t: (t / "s.toml").write_bytes(b"\xff\xfe\x00\x01"), 1,
     r"s.toml is not UTF-8 text: a scenario is a TOML text file"),
    ("scenario-zip", ["simulate", "{tmp}/s.xlsx"], lambda t: _zip(t / "s.xlsx", {"xl/workbook.xml": "<w/>"}), 1,
     r"s.xlsx is a zip archive \(an SSP or FMU needs its own suffix, .ssp or .fmu\): a scenario is a TOML text"),
    ("scenario-deep-nesting", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", "a = " + "[" * 100000 + "]" * 100000), 1, r"nested too deeply|not valid TOML"),
    ("scenario-unknown-key", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "stop_tme = 3\n"), 1,
     r"unknown key\(s\) stop_tme \(did you mean stop_time\?\)"),
    ("scenario-step-list", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "step = [0.05]\n"), 1,
     r"step = \[0.05\] must be a number of seconds"),
    ("scenario-sets-a-connected-input", ["simulate", "--set", "controller.phi=0.3", "--stop-time", "1",
                                         "--fmu-dir", "{fmus}", "--out", "{tmp}/o"], None, 1,
     r"--set: controller.phi = 0.3, but controller.phi is an input connected to estimator.phi_hat: it takes its "
     r"value from there at every step"),
    ("scenario-step-in-rad", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", 'step = "0.1 rad"'), 1,
     r"step = '0.1 rad' is in rad, not a time: give seconds"),
    ("scenario-stop-in-deg-s", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", 'stop_time = "5 deg/s"'),
     1, r"stop_time = '5 deg/s' is in rad/s, not a time"),
    ("scenario-parameters-string", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", 'parameters = "x"\n'), 1, r"parameters must be a table"),
    ("scenario-stop-bool", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "stop_time = true\n"), 1,
     r"stop_time = True must be a number"),
    ("scenario-seed-float", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "seed = 1.5\n"), 1,
     r"seed = 1.5 must be a whole number"),
    ("scenario-seed-huge", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "seed = 4294967297\n"), 1,
     r"seed = 4294967297 must be a whole number from 0 to 2147483647"),
    ("scenario-negative-step", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", "step = -0.05\n"), 1,
     r"step = -0.05 must be a finite number > 0"),
    ("scenario-bad-algorithm", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", 'algorithm = "newton"\n'), 1, r"algorithm = 'newton' must be"),
    ("scenario-bad-estimator-initial", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", 'estimator_initial = "guess"\n'), 1, r"estimator_initial = 'guess' must be"),
    ("scenario-param-without-dot", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", '[parameters]\nJ_xx = 2.0\n'), 1, r"parameter 'J_xx' must be written"),
    ("scenario-param-table", ["simulate", "{tmp}/s.toml"],
     lambda t: _write(t / "s.toml", '[parameters]\n"plant.J_xx" = [1, 2]\n'), 1, r"must be a number or a string"),
    ("scenario-unknown-component", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1.0\n[parameters]\n"plnt.J_xx" = 2.0\n'), 1,
     r"no component 'plnt'.*did you mean plant"),
    ("scenario-unknown-variable", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1.0\n[parameters]\n"plant.Jxx" = 2.0\n'), 1,
     r"has no variable 'Jxx'.*did you mean J_xx"),
    ("scenario-missing-ssp", ["simulate", "{tmp}/s.toml"], lambda t: _write(t / "s.toml", 'system = "x.ssp"\n'), 1,
     r"SSP file .*x.ssp does not exist"),
    ("scenario-replace-missing", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1.0\n[replace]\nplant = "none.fmu"\n'), 1,
     r"FMU file .*none.fmu does not exist"),
    ("scenario-replace-unknown", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1.0\n[replace]\nplnt = "none.fmu"\n'), 1,
     r"FMU file|replace names component"),
    ("scenario-not-whole-steps", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1.01\n'), 1, r"is not a whole number of steps"),
    # -- command-line values ------------------------------------------------------------------------
    ("cli-stop-time-text", ["simulate", "--stop-time", "ten"], None, 2, r"invalid float value: 'ten'"),
    ("cli-stop-time-huge", ["simulate", "--stop-time", "1e308", "--fmu-dir", "{fmus}", "--out", "{tmp}/o"], None, 1,
     r"more steps than a run can count"),
    ("cli-stop-time-rows", ["simulate", "--stop-time", "1e12", "--fmu-dir", "{fmus}", "--out", "{tmp}/o"], None, 1,
     r"would record .* rows .* more than max_rows"),
    ("cli-stop-time-nan", ["simulate", "--stop-time", "nan", "--fmu-dir", "{fmus}", "--out", "{tmp}/o"], None, 1,
     r"stop_time = nan must be finite|must be finite"),
    ("cli-step-zero", ["simulate", "--step", "0", "--fmu-dir", "{fmus}"], None, 1, r"step = 0.0 must be a finite"),
    ("cli-step-tiny", ["simulate", "--step", "1e-6", "--fmu-dir", "{fmus}", "--out", "{tmp}/o"], None, 1,
     r"would record 60000002 rows"),
    ("cli-seed-2-32", ["simulate", "--seed", str(2**32 + 1), "--fmu-dir", "{fmus}"], None, 1,
     r"seed = 4294967297 must be a whole number from 0 to 2147483647"),
    ("cli-seed-2-80", ["simulate", "--seed", str(2**80), "--fmu-dir", "{fmus}"], None, 1, r"must be a whole number"),
    ("cli-seed-negative", ["simulate", "--seed", "-3", "--fmu-dir", "{fmus}"], None, 1, r"must be a whole number"),
    ("cli-seed-text", ["simulate", "--seed", "one"], None, 2, r"invalid int value: 'one'"),
    ("cli-algorithm", ["simulate", "--algorithm", "euler"], None, 2, r"invalid choice: 'euler'"),
    ("cli-order-unknown", ["simulate", "--order", "estimator,ctrl,plant", "--fmu-dir", "{fmus}", "--stop-time", "1",
                           "--out", "{tmp}/o"], None, 1, r"execution order names 'ctrl', which is not a component"),
    ("cli-order-incomplete", ["simulate", "--order", "estimator,plant", "--fmu-dir", "{fmus}", "--stop-time", "1",
                              "--out", "{tmp}/o"], None, 1, r"leaves out controller"),
    ("cli-record-every-zero", ["simulate", "--record-every", "0", "--fmu-dir", "{fmus}"], None, 1,
     r"record_every = 0 must be a whole number >= 1"),
    ("cli-unknown-option", ["simulate", "--stoptime", "3"], None, 2, r"unrecognized arguments|ambiguous option"),
    ("cli-format-unknown", ["simulate", "--format", "xlsx"], None, 2, r"argument --format: invalid choice: 'xlsx'"),
    ("cli-format-empty", ["simulate", "--format", ""], None, 2, r"argument --format: invalid choice: ''"),
    ("cli-no-subcommand", [], None, 2, r"required: command|the following arguments are required"),
    ("cli-step-timeout-negative", ["simulate", "--step-timeout", "-1", "--fmu-dir", "{fmus}"], None, 2,
     r"--step-timeout -1.0 must be a positive number"),
    # -- --set values ---------------------------------------------------------------------------------
    ("set-no-equals", ["simulate", "--set", "plant.J_xx"], None, 2, r"--set 'plant.J_xx' must be written NAME=VALUE"),
    ("set-unknown-variable", ["simulate", "--set", "plant.J_x=2", "--fmu-dir", "{fmus}"], None, 1,
     r"has no variable 'J_x'; did you mean .*J_xx"),
    ("set-string-into-real", ["simulate", "--set", "plant.J_xx=heavy", "--fmu-dir", "{fmus}"], None, 1,
     r"plant.J_xx is Real; 'heavy' \(str\) does not fit"),
    ("set-seed-2-70", ["simulate", "--set", "plant.seed=2**70", "--fmu-dir", "{fmus}"], None, 1,
     r"plant.seed is Integer; '2\*\*70' \(str\) does not fit"),
    ("set-seed-too-big", ["simulate", "--set", "plant.seed=99999999999", "--fmu-dir", "{fmus}"], None, 1,
     r"plant.seed = 99999999999 does not fit an FMI Integer"),
    ("set-output", ["simulate", "--set", "plant.phi=1", "--fmu-dir", "{fmus}"], None, 1,
     r"plant.phi is a output variable; only parameters and inputs take a start value|is a output"),
    ("set-bad-parameter-value", ["simulate", "--set", "plant.J_xx=-1", "--stop-time", "1", "--fmu-dir", "{fmus}",
                                 "--out", "{tmp}/o", "--no-plots"], None, 1, r"J_xx"),
    ("set-bad-choice", ["simulate", "--set", "estimator.variant=UKF", "--stop-time", "1", "--fmu-dir", "{fmus}",
                        "--out", "{tmp}/o", "--no-plots"], None, 1, r"variant = 'UKF' is not allowed"),
    ("set-bad-unit", ["simulate", "--set", "controller.k_db=1 furlong", "--fmu-dir", "{fmus}"], None, 1,
     r"controller.k_db is Real in rad; '1 furlong' is not a number: give it in SI, or as a number with one of the "
     r"units deg, deg/s, rad, rad/s, s"),
    ("scenario-unit-spelt-out", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1\n[parameters]\n"plant.phi0" = "-50 degrees"\n'), 1,
     r"plant.phi0 is Real in rad; '-50 degrees' is not a number: .*\(as '1.5 deg'\)"),
    # -- output folders ---------------------------------------------------------------------------------
    ("out-is-a-file", ["simulate", "--stop-time", "1", "--out", "{tmp}/f", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "f", "x"), 1, r"--out .*f is a file; --out names a folder"),
    ("out-under-a-file", ["simulate", "--stop-time", "1", "--out", "{tmp}/f/sub", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "f", "x"), 1, r"cannot make the folder"),
    ("export-ssp-arguments-swapped", ["export-ssp", "{tmp}/s.toml", "{tmp}/x.ssp", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", "stop_time = 1\n"), 1,
     r"the SSP file to write, .*s.toml, is a .toml file: the output comes first"),
    ("export-ssp-to-folder", ["export-ssp", "{tmp}", "--fmu-dir", "{fmus}"], None, 1,
     r"is a folder; give the file to write, e\.g\. .*\.ssp"),
    ("export-ssp-under-a-file", ["export-ssp", "{tmp}/f/x.ssp", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "f", "x"), 1, r"the SSP file .*x.ssp: cannot make its folder"),
    ("compare-out-file", ["compare", "{tmp}/a", "{tmp}/a", "--out", "{tmp}/f"],
     lambda t: (_write(t / "f", "x"), _write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n")), 1,
     r"--out .*f is a file"),
    # -- FMU and SSP files --------------------------------------------------------------------------------
    ("validate-not-zip", ["validate", "{tmp}/x.fmu"], lambda t: _write(t / "x.fmu", "hello"), 1,
     r"is not an FMU \(not a zip archive\)"),
    ("validate-missing", ["validate", "{tmp}/x.fmu"], None, 1, r"FMU file .*x.fmu does not exist"),
    ("info-folder", ["info", "{tmp}"], None, 1, r"is a folder; give an \.fmu file"),
    ("validate-folder", ["validate", "{tmp}"], None, 1, r"is a folder; give an \.fmu file"),
    ("host-env-folder", ["host-env", "{tmp}"], None, 1, r"is a folder; give an \.fmu file"),
    ("build-out-under-a-file", ["build", "--out", "{tmp}/f/fmus"], lambda t: _write(t / "f", "x"), 1,
     r"cannot make the folder"),
    ("info-zip-without-md", ["info", "{tmp}/x.fmu"], lambda t: _zip(t / "x.fmu", {"a.txt": "x"}), 1,
     r"has no modelDescription.xml"),
    ("info-entities", ["info", "{tmp}/x.fmu"],
     lambda t: _zip(t / "x.fmu", {"modelDescription.xml": '<?xml version="1.0"?><!DOCTYPE a [<!ENTITY b "c">]><a/>'}),
     1, r"refused: the XML declares a DTD or entities"),
    ("info-fmi1", ["info", "{tmp}/x.fmu"],
     lambda t: _zip(t / "x.fmu", {"modelDescription.xml": '<?xml version="1.0"?><fmiModelDescription fmiVersion="1.0" '
                                  'modelName="m" modelIdentifier="m" guid="g" numberOfContinuousStates="0" '
                                  'numberOfEventIndicators="0"/>'}), 1, r"FMI 1.0 FMU|cannot read the model description"),
    ("replace-not-fmu", ["simulate", "--replace", "plant={tmp}/x.fmu", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "x.fmu", "x"), 1, r"is not an FMU \(not a zip archive\)"),
    ("simulate-ssp-not-zip", ["simulate", "{tmp}/x.ssp"], lambda t: _write(t / "x.ssp", "x"), 1,
     r"is not an SSP file|not a readable zip"),
    ("simulate-ssp-bad-xml", ["simulate", "{tmp}/x.ssp"],
     lambda t: _zip(t / "x.ssp", {"SystemStructure.ssd": "<ssd:System"}), 1, r"is not valid XML"),
    ("simulate-ssp-no-ssd", ["simulate", "{tmp}/x.ssp"], lambda t: _zip(t / "x.ssp", {"a.txt": "x"}), 1,
     r"has no SystemStructure.ssd"),
    ("simulate-ssp-zip-slip", ["simulate", "{tmp}/x.ssp"],
     lambda t: _zip(t / "x.ssp", {"../evil.txt": "x", "SystemStructure.ssd": "<a/>"}), 1, r"has a '..' part"),
    ("libcosim-missing", ["cosim-libcosim", "{tmp}/x.ssp"], None, 1, r"SSP file .*x.ssp does not exist"),
    ("libcosim-not-zip", ["cosim-libcosim", "{tmp}/x.ssp"], lambda t: _write(t / "x.ssp", "x"), 1,
     r"not a readable zip archive|is not an SSP"),
    ("libcosim-source-outside", ["cosim-libcosim", "{tmp}/x.ssp", "--stop-time", "1"],
     lambda t: _zip(t / "x.ssp", {"SystemStructure.ssd":
                                  '<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/'
                                  'SystemStructureDescription" version="1.0" name="s"><ssd:System name="s">'
                                  '<ssd:Elements><ssd:Component name="d" source="../../outside/X.fmu"/>'
                                  '</ssd:Elements></ssd:System></ssd:SystemStructureDescription>'}), 1,
     r"not a file inside the SSP"),
    # -- compare ---------------------------------------------------------------------------------------
    ("compare-missing", ["compare", "{tmp}/a", "{tmp}/b"], None, 1, r"is neither a results folder"),
    ("compare-one-run", ["compare", "{tmp}/a"], lambda t: _write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n"), 2,
     r"at least two runs"),
    ("compare-garbage-csv", ["compare", "{tmp}/a", "{tmp}/b"],
     lambda t: (_write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n"), _write(t / "b" / "results.csv", "garbage")),
     1, r"has no time column|is not a results CSV"),
    ("compare-unknown-signal", ["compare", "{tmp}/a", "{tmp}/a", "--signal", "x.z"],
     lambda t: _write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n"), 1, r"signal\(s\) x.z are not in every run"),
    ("compare-garbage-parquet", ["compare", "{tmp}/a", "{tmp}/b.parquet"],
     lambda t: (_write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n"), _write(t / "b.parquet", "garbage")), 1,
     r"b.parquet cannot be read as Parquet .*--format csv"),
    ("compare-unclosed-parquet", ["compare", "{tmp}/a", "{tmp}/b"],
     lambda t: (_write(t / "a" / "results.csv", "time,x.y\n0.0,1.0\n"), _unclosed_parquet(t / "b")), 1,
     r"results.parquet cannot be read as Parquet .*killed outright"),
    # -- regression cases and baselines ------------------------------------------------------------------
    ("regress-missing", ["regress", "{tmp}/regress_x.toml"], None, 1, r"does not exist|no case file"),
    ("regress-bad-case-key", ["regress", "{tmp}/regress_x.toml"],
     lambda t: _write(t / "regress_x.toml", 'scenario = "s.toml"\ntolerence = 1\n'), 1, r"tolerence"),
    ("regress-missing-baseline", ["regress", "{tmp}/regress_x.toml", "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "s.toml", "stop_time = 0.5\n"), _write(t / "regress_x.toml", 'scenario = "s.toml"\n')), 1,
     r"no baseline|--update"),
    ("regress-corrupt-baseline", ["regress", "{tmp}/regress_x.toml", "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "s.toml", "stop_time = 0.5\n"), _write(t / "regress_x.toml", 'scenario = "s.toml"\n'),
                _write(t / "x.json", "{not json"), (t / "x.csv.gz").write_bytes(b"\x1f\x8bgarbage")), 1,
     r"baseline|x.json|x.csv.gz"),
    ("regress-wrong-shape-baseline", ["regress", "{tmp}/regress_x.toml", "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "s.toml", "stop_time = 0.5\n"), _write(t / "regress_x.toml", 'scenario = "s.toml"\n'),
                _write(t / "x.json", "[1, 2, 3]"), (t / "x.csv.gz").write_bytes(gzip.compress(b""))), 1,
     r"baseline|x.json"),
    ("regress-junit-into-folder", ["regress", "{tmp}/regress_x.toml", "--junit-xml", "{tmp}", "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "s.toml", "stop_time = 0.5\n"), _write(t / "regress_x.toml", 'scenario = "s.toml"\n')), 1,
     r"junit|folder|baseline"),
    ("regress-junit-disk-full", ["regress", "{tmp}/regress_x.toml", "--update", "--junit-xml", "/dev/full",
                                 "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "s.toml", "stop_time = 0.5\n"), _write(t / "regress_x.toml", 'scenario = "s.toml"\n')), 1,
     r"--junit-xml /dev/full: cannot write the report \(No space left on device\)"),
    ("campaign-max-runs-negative", ["campaign", "--runs", "2", "--max-runs", "-5", "--fmu-dir", "{fmus}", "--out",
                                    "{tmp}/c"], None, 2, r"--max-runs -5 must be a whole number >= 1"),
    ("campaign-identical-runs", ["campaign", "--runs", "3", "--stop-time", "0.5", "--fmu-dir", "{fmus}", "--out",
                                 "{tmp}/c"], None, 1,
     r"the campaign's 3 runs would be identical: nothing varies between them \(no --vary\); add --vary seed"),
    ("campaign-too-many-runs", ["campaign", "--runs", "100000000", "--fmu-dir", "{fmus}", "--out", "{tmp}/c"], None, 1,
     r"the campaign has 100000000 runs, more than it holds \(--max-runs 100000\)"),
    ("regress-junit-under-a-file", ["regress", "{tmp}/regress_x.toml", "--junit-xml", "{tmp}/f/r.xml",
                                    "--fmu-dir", "{fmus}"],
     lambda t: (_write(t / "f", "x"), _write(t / "s.toml", "stop_time = 0.5\n"),
                _write(t / "regress_x.toml", 'scenario = "s.toml"\n')), 1, r"--junit-xml .*r.xml: cannot make its folder"),
    # -- docs, bench, analyse ---------------------------------------------------------------------------
    ("docs-into-folder", ["docs", "--file", "{tmp}", "--fmu-dir", "{fmus}"], None, 1, r"folder|cannot"),
    ("docs-no-blocks", ["docs", "--file", "{tmp}/p.md", "--fmu-dir", "{fmus}"], lambda t: _write(t / "p.md", "# x\n"),
     1, r"has 0 blocks 'interface"),
    ("bench-missing", ["bench", "{tmp}/rec.csv"], None, 1, r"does not exist|cannot read|no such"),
    ("bench-mag-reference-nan", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("# mag_unit: nT", "# mag_unit: nT\n"
                                                                    "# mag_reference: nan, nan, nan")), 1,
     r"mag_reference is 'nan, nan, nan': it must be three finite numbers"),
    ("bench-mag-reference-zero", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}",
                                  "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("# mag_unit: nT", "# mag_unit: nT\n"
                                                                    "# mag_reference: 0, 0, 0")), 1,
     r"mag_reference is '0, 0, 0': .*not all zero"),
    ("bench-gyro-timing-header-unknown", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}",
                                          "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("# mag_unit: nT", "# mag_unit: nT\n"
                                                                    "# gyro_timing: End")), 1,
     r"gyro_timing is 'End': it is start .* or end .*, in lower case"),
    ("bench-recording-is-the-results-file", ["bench", "{tmp}/results.csv", "--out", "{tmp}", "--fmu-dir", "{fmus}",
                                             "--no-plots"],
     lambda t: _recording_variant(t / "results.csv", lambda s: s), 1,
     r"the recording .*results.csv is .*results.csv, a file the bench writes in .*: give another --out"),
    ("bench-garbage", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o"], lambda t: _write(t / "rec.csv", "garbage\n1,2\n"),
     1, r"rec.csv"),
    ("bench-gyro-in-deg-s", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_in_degrees(t / "rec.csv"), 1,
     r"rec.csv: no still interval .*if the gyro is in deg/s, convert it to rad/s"),
    ("bench-semicolons", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace(",", ";")), 1,
     r"rec.csv: the header line is separated by semicolons: the format is comma-separated"),
    ("bench-pandas-index", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("\ntime,", "\n,time,")), 1,
     r"rec.csv: column 1 of the header line has no name"),
    ("bench-clock-in-ms", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", _clock_in_ms), 0,
     r"warning: recording: 0.05 Hz, a sample every 20 s.*'# time_unit: ms'"),
    ("bench-gzip", ["bench", "{tmp}/rec.csv.gz", "--out", "{tmp}/o"],
     lambda t: _write_bytes(t / "rec.csv.gz", gzip.compress(
         (ROOT / "orchestrator" / "recordings" / "example.csv").read_bytes())), 1,
     r"rec.csv.gz: gzip-compressed, not a CSV text file: decompress it first \(gunzip\)"),
    ("bench-mat-transposed", ["bench", "{tmp}/t.mat", "--out", "{tmp}/o"], lambda t: _transposed_mat(t / "t.mat"), 1,
     r"imu_gyr is 3 x 50 where a BROAD trial has n x 3, n >= 2 samples \(transposed\?"),
    ("bench-workbook", ["bench", "{tmp}/rec.xlsx", "--out", "{tmp}/o"],
     lambda t: _zip(t / "rec.xlsx", {"xl/workbook.xml": "<workbook/>"}), 1,
     r"rec.xlsx: a zip archive .*export it as CSV"),
    ("bench-folder", ["bench", "{tmp}", "--out", "{tmp}/o"], None, 1, r"is a folder, not a file"),
    ("bench-option-out-of-range", ["bench", "{tmp}/rec.csv", "--mag-dev-weight", "-1", "--out", "{tmp}/o",
                                   "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s), 2,
     r"error: --mag-dev-weight -1.0 is not allowed: it must be a finite number >= 0"),
    ("bench-out-is-a-file", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/rec.csv"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s), 1, r"--out .*rec.csv is a file; --out names a folder"),
    ("analyse-missing", ["analyse", "{tmp}/nothing"], None, 1, r"nothing"),
    ("analyse-garbage-parquet", ["analyse", "{tmp}/r.parquet", "--no-probe", "--out", "{tmp}/o"],
     lambda t: _write(t / "r.parquet", "PAR1garbage"), 1, r"r.parquet cannot be read as Parquet"),
    ("analyse-header-only", ["analyse", "{tmp}/r", "--no-probe", "--no-reference", "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r", rows=""), 1, r"results.csv has its header but no rows"),
    ("analyse-bad-summary", ["analyse", "{tmp}/r", "--no-reference", "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r", summary='{"scenario": "x\u0001'), 1, r"summary.json is not valid JSON"),
    ("analyse-summary-a-list", ["analyse", "{tmp}/r", "--no-reference", "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r", summary="[1, 2]"), 1, r"summary.json is not a run's summary \(a JSON list"),
    ("analyse-all-nan", ["analyse", "{tmp}/r", "--no-probe", "--no-reference", "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r", value="nan"), 1, r"columns plant.phi, .* hold no finite number"),
    ("analyse-a-binary-file", ["analyse", "{tmp}/x.fmu", "--no-probe", "--out", "{tmp}/o"],
     lambda t: (t / "x.fmu").write_bytes(b"PK\x03\x04\x8f\xff\x00"), 1, r"is not a results CSV \(not UTF-8 text\)"),
    ("analyse-ssp-missing", ["analyse", "{tmp}/r", "--ssp", "{tmp}/none.ssp", "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r"), 1, r"--ssp: SSP file .*none.ssp does not exist"),
    ("analyse-algorithm-contradicts-the-record", ["analyse", "{tmp}/r", "--algorithm", "jacobi", "--no-reference",
                                                  "--out", "{tmp}/o"],
     lambda t: _loop_results(t / "r", summary='{"algorithm": "gauss-seidel"}'), 1,
     r"recorded with the gauss-seidel algorithm .*'jacobi' contradicts it"),
    # -- what the sweep of session 9 found -----------------------------------------------------------------
    ("simulate-ssp-stop-not-a-number", ["simulate", "{tmp}/x.ssp", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd(experiment='<ssd:DefaultExperiment startTime="0" stopTime="abc"/>')), 1,
     r"x.ssp: SystemStructure.ssd: DefaultExperiment stopTime = 'abc' is not a number of seconds"),
    ("simulate-ssp-stop-before-start", ["simulate", "{tmp}/x.ssp", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd(experiment='<ssd:DefaultExperiment startTime="0" stopTime="-1"/>')), 1,
     r"x.ssp: its DefaultExperiment: stop_time -1.0 must be after start_time 0.0; correct it"),
    ("simulate-ssp-connection-without-connector", ["simulate", "{tmp}/x.ssp", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd(connections='<ssd:Connection startElement="a" endElement="b" '
                                      'endConnector="u"/>')), 1, r"an ssd:Connection \(.*\) has no startConnector"),
    ("simulate-ssp-source-not-in-archive", ["simulate", "{tmp}/x.ssp", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd(elements='<ssd:Component name="d" source="resources/X.fmu"/>')), 1,
     r"component 'd' has source 'resources/X.fmu', which is not in the archive"),
    ("set-name-without-component", ["simulate", "--set", "psi0=1"], None, 2,
     r"--set psi0=1: the name must be component.variable \(e.g. plant.psi0\)"),
    ("out-empty", ["simulate", "--out", ""], None, 2, r"argument --out: an empty path"),
    ("out-fmu-dir-is-a-file", ["simulate", "--fmu-dir", "{tmp}/f"], lambda t: _write(t / "f", "x"), 1,
     r"--fmu-dir .*f is a file; --fmu-dir names a folder"),
    ("scenario-parameter-twice", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1\n[parameters]\n"plant.J_zz" = 2.0\n[parameters.plant]\nJ_zz = 3.0\n'),
     1, r"parameters set plant.J_zz twice, to 2.0 and 3.0"),
    ("scenario-show-order-unknown", ["scenario", "show", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1\norder = ["estimator", "controller", "plnt"]\n'), 1,
     r"execution order names 'plnt', which is not a component"),
    ("scenario-show-output-unknown", ["scenario", "show", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1\noutputs = ["plant.nosuch"]\n'), 1, r"has no variable 'nosuch'"),
    ("simulate-mapping-unknown-component", ["simulate", "--mapping", "plnt={tmp}/m.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "m.toml", '[variables]\nmeas_phi = "meas_phi"\n'), 1,
     r"mapping names component\(s\) plnt that the system does not have"),
    ("simulate-mapping-unknown-name", ["simulate", "--mapping", "plant={tmp}/m.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "m.toml", '[variables]\nmeas_phii = "meas_phi"\n'), 1,
     r"maps meas_phii, which component 'plant''s interface does not have; did you mean meas_phi"),
    ("simulate-mapping-unknown-table", ["simulate", "--mapping", "plant={tmp}/m.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "m.toml", '[variables]\nmeas_phi = "meas_phi"\n[extra]\nfoo = 1\n'), 1,
     r"m.toml: unknown key or table extra"),
    ("campaign-vary-unknown-function", ["campaign", "--runs", "2", "--vary", "controller.k_db=gauss(0,1)",
                                        "--fmu-dir", "{fmus}", "--out", "{tmp}/c"], None, 1,
     r"unknown function gauss; use uniform\(a,b\), normal\(m,s\) or linspace\(a,b,n\)"),
    ("campaign-vary-empty-value", ["campaign", "--runs", "2", "--vary", "controller.k_db=1,,2",
                                   "--fmu-dir", "{fmus}", "--out", "{tmp}/c"], None, 1, r"an empty value in the list"),
    ("campaign-vary-bad-unit", ["campaign", "--runs", "2", "--vary", "controller.k_db=1deg,2furlongs",
                                "--fmu-dir", "{fmus}", "--out", "{tmp}/c"], None, 1,
     r"--vary controller.k_db: the value '2furlongs' does not fit"),
    ("campaign-trajectories-onto-a-file", ["campaign", "--runs", "2", "--vary", "seed", "--stop-time", "0.5",
                                           "--keep-trajectories", "{tmp}/f", "--fmu-dir", "{fmus}", "--out",
                                           "{tmp}/c"], lambda t: _write(t / "f", "x"), 1,
     r"--keep-trajectories .*f is a file"),
    ("campaign-resume-damaged-journal", ["campaign", "--runs", "2", "--vary", "seed", "--stop-time", "0.5", "--resume",
                                         "--fmu-dir", "{fmus}", "--out", "{tmp}/c"],
     lambda t: _write(t / "c" / "runs.journal.jsonl", "garbage\n"), 1,
     r"runs.journal.jsonl cannot be resumed: its first line is not a campaign journal's header"),
    ("libcosim-stop-nan", ["cosim-libcosim", "{tmp}/x.ssp", "--stop-time", "nan", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd()), 1, r"stop time nan s must be a finite number of seconds > 0"),
    ("libcosim-step-zero", ["cosim-libcosim", "{tmp}/x.ssp", "--stop-time", "1", "--step", "0", "--out", "{tmp}/o"],
     lambda t: _zip(t / "x.ssp", _ssd()), 1, r"step 0.0 s must be a finite number of seconds from 1 ns"),
    ("host-env-not-zip", ["host-env", "{tmp}/x.fmu"], lambda t: _write(t / "x.fmu", "x"), 1,
     r"x.fmu is not an FMU \(not a readable zip archive"),
    ("host-env-another-tools-fmu", ["host-env", "{tmp}/x.fmu"],
     lambda t: _zip(t / "x.fmu", {"modelDescription.xml": "<fmiModelDescription/>"}), 1,
     r"has no resources/airbearing_runtime.cfg: it was not built with this project's runtime"),
    ("info-not-a-model-description", ["info", "{tmp}/x.fmu"],
     lambda t: _zip(t / "x.fmu", {"modelDescription.xml": "<foo/>"}), 1, r"has the root element <foo>"),
    ("compare-time-backwards", ["compare", "{tmp}/a", "{tmp}/b"],
     lambda t: _two_runs(t, "0.0,1.0\n0.1,2.0\n0.05,3.0\n"), 1,
     r"time does not increase at data row 3 \(t = 0.05 s after 0.1 s\)"),
    ("compare-no-overlap", ["compare", "{tmp}/a", "{tmp}/b"],
     lambda t: _two_runs(t, "10.0,1.0\n10.05,2.0\n"), 1, r"share no time of the reference's rows"),
    ("compare-row-cut-short", ["compare", "{tmp}/a", "{tmp}/b"],
     lambda t: _two_runs(t, "0.0,1.0\n0.05\n"), 1, r"results.csv line 3 has 1 values, its header 2 columns"),
    ("compare-empty-signal", ["compare", "{tmp}/a", "{tmp}/a", "--signal", ""],
     lambda t: _two_runs(t, "0.0,1.0\n"), 2, r"--signal: an empty name"),
    ("export-ssp-over-a-results-file", ["export-ssp", "{tmp}/r.csv", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "r.csv", "time,x.y\n0.0,1.0\n"), 1, r"r.csv exists and is not an SSP file \(.csv\)"),
    ("export-ssp-order-unknown", ["export-ssp", "{tmp}/x.ssp", "--order", "a,b,c", "--fmu-dir", "{fmus}"], None, 1,
     r"execution order names 'a', which is not a component"),
    ("export-ssp-nan-parameter", ["export-ssp", "{tmp}/x.ssp", "--set", "controller.k_db=nan", "--fmu-dir", "{fmus}"],
     None, 1, r"controller.k_db = nan cannot be written into an SSP file"),
    ("bench-header-only", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.partition("\ntime,")[0] + "\ntime,"
                                  + s.partition("\ntime,")[2].partition("\n")[0] + "\n"), 1,
     r"rec.csv: no data rows after the header"),
    ("bench-quaternion-zero", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", _zero_quaternions), 1,
     r"the reference quaternion of data row 1 has norm 0 .*check the columns q_ref_w .. q_ref_z"),
    ("bench-frame-twice", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("# frame: ENU\n", "# frame: ENU\n# frame: NED\n")),
     1, r"the header gives frame twice, as 'ENU' and 'NED'"),
    ("bench-movement-2", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace(",1\n", ",2\n")), 1,
     r"movement is 2 in data row \d+: it is 1 for a sample the error measures count"),
    ("bench-clock-far-too-fast", ["bench", "{tmp}/rec.csv", "--out", "{tmp}/o", "--fmu-dir", "{fmus}", "--no-plots"],
     lambda t: _recording_variant(t / "rec.csv", lambda s: s.replace("# source:", "# time_unit: us\n# source:")), 1,
     r"rec.csv: 5e\+07 Hz, a sample every 2e-08 s, where an IMU records at a few kHz at most: its time_unit is 'us'"),
    ("simulate-isolate-empty", ["simulate", "--isolate", "", "--stop-time", "0.5", "--fmu-dir", "{fmus}", "--out",
                                "{tmp}/o", "--no-plots"], None, 1, r"isolate names no component"),
    ("simulate-replacement-with-other-names", ["simulate", "--replace", "plant={tmp}/x.fmu", "--fmu-dir", "{fmus}"],
     lambda t: _copy_reference_fmu("VanDerPol.fmu", t / "x.fmu"), 1,
     r"component 'plant' \(Van der Pol oscillator\), the replacement, has none of the connected variables "
     r"meas_phi, .*give a name-mapping file \(--mapping plant=names.toml"),
    ("simulate-mapping-two-onto-one", ["simulate", "--mapping", "plant={tmp}/m.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "m.toml", '[variables]\nmeas_phi = "meas_phi"\nmeas_psi = "meas_phi"\n'), 1,
     r"maps both meas_phi and meas_psi onto 'meas_phi'"),
    ("set-unit-of-another-kind", ["simulate", "--set", "controller.k_db=0.5 s", "--fmu-dir", "{fmus}"], None, 1,
     r"controller.k_db is in rad; '0.5 s' is in s: give it in rad"),
    ("scenario-unit-into-a-whole-number", ["simulate", "{tmp}/s.toml", "--fmu-dir", "{fmus}"],
     lambda t: _write(t / "s.toml", 'stop_time = 1\n[parameters]\n"plant.seed" = "3 deg"\n'), 1,
     r"plant.seed is Integer; '3 deg' is a quantity in rad, not a whole number"),
    ("export-ssp-an-fmu-as-scenario", ["export-ssp", "{tmp}/x.ssp", "{tmp}/y.fmu", "--fmu-dir", "{fmus}"],
     lambda t: _zip(t / "y.fmu", {"modelDescription.xml": "<a/>"}), 1,
     r"y.fmu is an FMU, not a scenario file: to run it in the system, name it with --replace"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_an_exit_status(case, tmp_path, fmu_dir, built_fmus, capsys, monkeypatch):
    name, argv, setup, status, message = case
    tmp = tmp_path / "work"
    tmp.mkdir()
    temp = tmp_path / "tmpdir"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))
    monkeypatch.chdir(tmp)
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    if setup is not None:
        setup(tmp)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    args = [a.replace("{tmp}", str(tmp)).replace("{fmus}", str(fmu_dir)) for a in argv]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    assert code == status, f"{name}: exit {code}, expected {status}; stderr: {err}"
    assert "Traceback" not in err + out, f"{name}: a traceback reached the user:\n{err}"
    lines = [line for line in err.splitlines() if line.strip()]
    # a regression case that cannot compare is a FAIL of its own in the report, the other cases still run
    if status == 1 and not name.startswith(("regress-missing-baseline", "regress-corrupt-baseline",
                                            "regress-wrong-shape-baseline")):
        errors = [line for line in lines if line.startswith("airbearing: error: ")]
        tail = [line for line in lines if not line.startswith(("airbearing: the rows done so far",
                                                               "airbearing: no row was computed"))]
        # progress lines may come before the error; a failed run adds where its rows are
        assert len(errors) == 1 and tail[-1] == errors[0], f"{name}: {err!r}"
    assert re.search(message, err + out), f"{name}: {err + out!r} does not match {message!r}"
    # nothing written outside the work folder, no temporary file left behind
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert all(p.parts[0] == "work" for p in after if p not in before), f"{name}: wrote {set(after) - set(before)}"
    assert list(temp.iterdir()) == [], f"{name}: left {list(temp.iterdir())} in TMPDIR"


def test_the_suite_covers_every_family():
    families = {c[0].split("-")[0] for c in CASES}
    assert len(CASES) >= 60
    assert {"scenario", "cli", "set", "out", "validate", "info", "simulate", "libcosim", "compare", "regress",
            "docs", "bench", "analyse"} <= families
