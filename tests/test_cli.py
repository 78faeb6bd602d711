"""The command line: JSON schemas, text output, plots, and one clear line per error."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocaprec.cli import main
from mocaprec.engine import MODEL_JOINTS, load_clip

from conftest import DATA

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_inspect_json(capsys, data_dir):
    path = DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz"
    code, out, err = run(capsys, "inspect", str(path), "--json")
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert doc["frames"] == 273 and doc["fps"] == 30.0
    assert doc["joints"][:2] == ["joint_Root", "Hips"] and len(doc["joints"]) == 22
    assert list(doc["mapping"]) == list(MODEL_JOINTS)
    assert doc["mapping"]["l_shoulder"] == "UpperArm_L"
    assert doc["up_axis"] == "+y"
    assert doc["duration"] == pytest.approx(273 / 30)
    assert doc["hierarchy"][1] == {
        "name": "Hips",
        "parent": "joint_Root",
        "offset": pytest.approx([-0.726466, 93.3139, -2.00062]),  # this session's calibration
        "channels": ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"],
    }


def test_inspect_text_of_a_sample(capsys):
    code, out, _ = run(capsys, "inspect", "sample:run")
    assert code == 0
    assert "68 frames at 30 fps" in out and "l_elbow     = LowerArm_L" in out


def test_features_json_matches_the_library(capsys, data_dir):
    path = DATA / "dataset-2" / "dataset-2_run_normal_002.bvh.gz"
    code, out, _ = run(capsys, "features", str(path), "--json")
    assert code == 0
    doc = json.loads(out)
    clip = load_clip(path)
    assert doc["frames"] == clip.motion.n_frames and doc["fps"] == 30.0
    assert doc["code_bits"] == {"front": 8, "left": 4, "high": 2, "far": 1}
    assert list(doc["joints"]) == list(MODEL_JOINTS)
    for k, name in enumerate(MODEL_JOINTS):
        j = doc["joints"][name]
        assert j["codes"] == clip.codes[:, k].tolist()
        assert j["keyspaces"] == clip.keyspaces[name].raw.tolist()
        assert j["noise"] == clip.keyspaces[name].noise.tolist()
        assert j["absorbed"] == clip.keyspaces[name].absorbed.tolist()
        assert sum(length for _, _, length in j["keyspaces"]) == doc["frames"]
        np.testing.assert_allclose(j["seconds"], np.array(j["keyspaces"])[:, 2] / 30, atol=1e-6)
    assert doc["scheme"]["noise_seconds"] == 0.1


def test_features_noise_option_and_text(capsys):
    code, out, _ = run(capsys, "features", "sample:walk", "--noise", "0.3")
    assert code == 0
    assert "noise < 9 frames" in out
    assert out.splitlines()[2].startswith("root")


def test_features_plot_writes_a_png(capsys, tmp_path):
    png = tmp_path / "k.png"
    code, out, _ = run(capsys, "features", "sample:raise-left-hand", "--plot", str(png))
    assert code == 0 and f"written to {png}" in out
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_samples_lists_shipped_clips(capsys):
    code, out, _ = run(capsys, "samples")
    assert code == 0
    names = [line.split()[0] for line in out.splitlines()]
    assert {"sample:walk", "sample:run", "sample:raise-left-hand", "sample:wave-both-hands"} <= set(
        names
    )


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["inspect", "/no/such/file.bvh"], "cannot read the file"),
        (["features", "sample:nope"], "no sample clip 'nope'"),
        (["inspect", "sample:walk", "--up", "sideways"], "expected an axis"),
    ],
)
def test_errors_are_one_clear_line(capsys, args, words):
    code, out, err = run(capsys, *args)
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and err.startswith("mocaprec: error: ") and words in err


def test_broken_file_error_names_line(capsys, tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n}\n")
    code, _, err = run(capsys, "inspect", str(bad))
    assert code == 1 and f"{bad}:4: expected 'OFFSET x y z'" in err


def test_unmappable_skeleton_error(capsys, tmp_path):
    bad = tmp_path / "blob.bvh"
    bad.write_text(
        "HIERARCHY\nROOT blob\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
        "  End Site\n  {\n    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n"
    )
    code, _, err = run(capsys, "features", str(bad))
    assert code == 1 and "no joint found for root" in err and "source joints: blob" in err


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """``mocaprec query ... --json | head -1``: the pipe's reader closes before the output is
    written; the command stops without a traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mocaprec", "query", "sample:demo", "sample:walk",
         "--windows", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
    )  # fmt: skip
    proc.stdout.close()  # gone before the first line (the command takes a second to start)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()


def test_version_is_the_package_s(capsys):
    import mocaprec

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"mocaprec {mocaprec.__version__}"
    out = subprocess.run([sys.executable, "-m", "mocaprec", "--version"], capture_output=True,
                         text=True, check=True).stdout  # fmt: skip
    assert out.strip() == f"mocaprec {mocaprec.__version__}"


def test_the_facade_names_what_it_exports_and_its_example_runs():
    import doctest

    import mocaprec

    missing = [name for name in mocaprec.__all__ if not hasattr(mocaprec, name)]
    assert not missing
    result = doctest.testmod(mocaprec)
    assert result.attempted >= 4 and result.failed == 0


#: the facade's names, exactly: one added or removed is a change of the public API
EXPORTED = {
    "KEYPOINT_LAYOUTS", "MODEL_JOINTS", "KeyspaceChange", "OnlineKeyspaces", "Session",
    "decode_osc_message", "keypoint_positions",
    "BvhError", "ClipFeatures", "Evaluation", "Frame", "LabelEvent", "Library", "LibraryError",
    "Match", "MatchEvent", "MocapError", "Motion", "NearClip", "QueryResult", "QueryStats",
    "Recognizer", "ReplaySettings", "Service", "ServiceSettings", "SessionSettings",
    "SkeletonError", "StateEvent", "TrainSettings", "TransportError", "WINDOW_HOP",
    "WINDOW_SECONDS", "__version__", "build_library", "clip_features", "clip_motion",
    "clip_sequences", "evaluate", "hand_rises", "label_timeline", "library_path", "load_bvh",
    "load_clip", "load_library", "query", "query_frames", "query_rule",
    "sample_path", "save_library", "train", "window_ranges",
}  # fmt: skip


def test_exported_members():
    """What ``mocaprec`` exports is this list, each name defined where the facade says (its
    ``__module__`` under mocaprec) and listed for type checkers too."""
    import ast

    import mocaprec

    assert set(mocaprec.__all__) == EXPORTED
    assert set(dir(mocaprec)) >= EXPORTED
    for name in EXPORTED - {"__version__", "WINDOW_HOP", "WINDOW_SECONDS", "KEYPOINT_LAYOUTS",
                            "MODEL_JOINTS"}:  # fmt: skip
        member = getattr(mocaprec, name)
        assert member.__module__.startswith("mocaprec."), name
    tree = ast.parse(Path(mocaprec.__file__).read_text())
    typed = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
             for a in node.names} - {"annotations", "TYPE_CHECKING", "Any"}  # fmt: skip
    assert typed | {"__version__"} == EXPORTED
    with pytest.raises(AttributeError, match="no attribute 'nearest'"):
        mocaprec.nearest  # noqa: B018


def test_import_mocaprec_loads_no_heavy_module():
    """``import mocaprec`` is quick: numba, faiss, numpy's work and aiomqtt load when a name
    that needs them is first used (the CLI's --version and --help need none)."""
    code = "import sys, mocaprec; print(sorted({'numba', 'faiss', 'aiomqtt', 'numpy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert out.strip() == "[]"


@pytest.mark.parametrize(
    ("args", "usage", "hint"),
    [
        (["query", "sample:demo", "sample:walk", "--tpo", "3"], "usage: mocaprec query", "--top"),
        (
            ["library", "build", "x", "-o", "x.lib", "--segmnt", "2"],
            "usage: mocaprec library build",
            "--segment",
        ),
        (["serve", "--bogus"], "usage: mocaprec serve", None),
    ],
)
def test_a_mistyped_option_gets_its_command_s_usage_and_a_suggestion(capsys, args, usage, hint):
    """`query --tpo 3` showed the top-level usage (`mocaprec [-h] [--version] COMMAND`),
    which says nothing of query's options, and no suggestion."""
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith(usage), err
    last = err.strip().splitlines()[-1]
    assert "unrecognized arguments" in last
    assert (f"(did you mean {hint}?)" in last) if hint else "did you mean" not in last


def test_serve_s_session_options_show_their_defaults(capsys):
    """--window, --hop, --timeout, --hold and --queue each say their default, read from the
    settings (a newcomer tuning a session sees where it starts)."""
    from mocaprec.engine.session import SessionSettings

    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    s = SessionSettings()
    for flag, value in (("--window", f"{s.window:g}"), ("--hop", f"{s.hop:g}"),
                        ("--timeout", f"{s.timeout:g}"), ("--hold", f"{s.hold:g}"),
                        ("--queue", f"{s.queue:,}")):  # fmt: skip
        said = re.search(rf"{flag} [A-Z]+ .{{0,120}}?\(default {re.escape(value)}[;)]", text)
        assert said, flag


def test_every_argument_of_every_command_has_help_that_says_its_default():
    import argparse

    from mocaprec.cli import build_parser
    from mocaprec.cli.options import shows_no_default

    def commands(parser, name):
        yield name, parser
        for action in parser._actions:  # argparse keeps subparsers only here
            if isinstance(action, argparse._SubParsersAction):
                for sub, p in action.choices.items():
                    yield from commands(p, f"{name} {sub}")

    checked = 0
    for name, parser in commands(build_parser(), "mocaprec"):
        text = parser.format_help()
        for action in parser._actions:
            if isinstance(
                action, argparse._HelpAction | argparse._VersionAction | argparse._SubParsersAction
            ):
                continue
            what = f"{name} {action.option_strings or action.dest}"
            assert action.help, f"{what} has no help"
            assert not shows_no_default(action), f"{what} does not say its default"
            checked += 1
        assert "%(default)" not in text  # every default rendered
    assert checked >= 150
