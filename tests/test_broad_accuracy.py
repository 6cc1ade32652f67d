"""benchmarks/broad_accuracy.py's machinery on synthetic recordings (BROAD itself is not needed)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import broad_accuracy as ba  # noqa: E402
from synthetic_recording import synthesize_recording  # noqa: E402

from fmus.player.recording import ours_to_reference_quaternion  # noqa: E402
from orchestrator.bench import BenchOptions, align_recording  # noqa: E402


def _trials():
    out = []
    for seed in (1, 2):
        rec = synthesize_recording(duration_s=4.0, still_s=2.0, seed=seed)
        al, _ = align_recording(rec, BenchOptions())
        out.append((f"synthetic_{seed}", rec, al, ours_to_reference_quaternion(rec.q_ref, rec.frame, rec.quaternion)))
    return out


def test_prefetch_in_two_processes_gives_the_scores_made_one_by_one(tmp_path):
    """--jobs: the candidates scored in two worker processes are the scores computed in this one, bit for
    bit, and are kept in the cache file; a second prefetch finds nothing left to do."""
    trials = _trials()
    names = list(ba.candidates())[1:3]
    cache = ba.Cache(tmp_path / "scores.json")
    ba.prefetch(trials, cache, 2, names)
    kept = ba.Cache(tmp_path / "scores.json").data
    for name in names:
        run = ba._run_candidate(ba.candidates()[name])
        for t in trials:
            assert tuple(kept[f"MEKF candidate: {name}"][t[0]]) == tuple(run(t))
    before = (tmp_path / "scores.json").stat().st_mtime_ns
    ba.prefetch(trials, cache, 2, names)
    assert (tmp_path / "scores.json").stat().st_mtime_ns == before


def test_folds_deal_the_sorted_trials_round_robin():
    names = [f"{i:02d}" for i in range(21)]
    folds = ba.folds(names)
    assert [len(f) for f in folds] == [7, 7, 7] and sorted(sum(folds, [])) == names
    assert folds[0][:3] == ["00", "03", "06"]



def test_bad_data_and_cache_are_one_line_and_an_exit_status(tmp_path, capsys):
    """A folder without trials (was an empty table and exit 0), a file that is not a trial, a cache that is not
    one (were tracebacks): one line naming the thing, exit 1 (2 for a --data that is not a folder)."""
    import re

    (tmp_path / "empty").mkdir()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "01_x.mat").write_bytes(b"not a MATLAB file")
    (tmp_path / "cache.json").write_text("[1, 2]")
    cases = [(["--data", str(tmp_path / "empty")], 1, r"holds 0 \.mat file\(s\): no BROAD trial"),
             (["--data", str(tmp_path / "bad"), "--tune"], 1, r"holds 1 \.mat file\(s\): --tune needs at least three"),
             (["--data", str(tmp_path / "bad")], 1, r"01_x\.mat: not a MATLAB file scipy can read"),
             (["--data", str(tmp_path / "bad"), "--cache", str(tmp_path / "cache.json")], 1,
              r"--cache .*cache\.json is not a score cache"),
             (["--data", str(tmp_path / "bad"), "--cache", str(tmp_path)], 1, r"--cache .* is a folder"),
             (["--data", str(tmp_path / "nothing")], 2, r"--data .*nothing is not a folder")]
    for argv, status, message in cases:
        try:
            code = ba.main(argv)
        except SystemExit as exc:  # argparse's error
            code = exc.code
        err = capsys.readouterr().err
        assert code == status and "Traceback" not in err, (argv, code, err)
        assert re.search(message, err), (argv, err)
        assert err.strip().splitlines()[-1].startswith("broad_accuracy.py: error: "), err
