"""Bad input of any kind to `hexapod-ros`, run as a user runs it (a subprocess): one line naming the
problem, a non-zero exit, never a Python traceback. The JSON-lines commands keep their protocol:
a malformed line is that line's {"error": "line N: ..."} and the other lines are answered."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ros_env, wait_for

CLI = [sys.executable, "-m", "hexapod_ros.cli.main"]
HOME_POSE = json.dumps({"pose": [0, 0, 0.25, 0, 0, 0]})
HOME_LENGTHS = json.dumps({"lengths": [0.25, 0.25, 0.25, 0.15, 0.15, 0.15]})


def run(*args: str, stdin: bytes = b"", env: dict | None = None, cwd: Path | None = None):
    """(exit code, stdout text, stderr text) of `hexapod-ros ARGS` with `stdin` bytes."""
    proc = subprocess.run([*CLI, *args], input=stdin, capture_output=True, timeout=300, env=env, cwd=cwd)
    return proc.returncode, proc.stdout.decode(), proc.stderr.decode()


def assert_one_line_error(err: str, command: str, *needles: str) -> None:
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert err.startswith(f"hexapod-ros {command}: "), err
    for needle in needles:
        assert needle in err, (needle, err)


def json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines()]


# --- malformed request lines: that line's error, the others answered, exit 1 -----------------

@pytest.mark.parametrize(("command", "request_key", "good"), [("ik", "pose", HOME_POSE), ("fk", "lengths", HOME_LENGTHS)])
def test_a_400_digit_integer_is_that_lines_error(command, request_key, good):
    huge = "1" + "0" * 399
    values = [huge, "0", "0.25", "0", "0", "0"] if request_key == "pose" else [huge] + ["0.25"] * 5
    line = f'{{"{request_key}": [{", ".join(values)}]}}'
    rc, out, err = run(command, stdin=f"{line}\n{good}\n".encode())
    assert rc == 1 and err == ""
    first, second = json_lines(out)
    assert first["error"].startswith("line 1: number 1000") and "beyond the float range" in first["error"]
    assert len(first["error"]) < 120  # an excerpt, not the 400 digits
    assert "error" not in second and second["ok"] is True


def test_deep_nesting_is_that_lines_error():
    rc, out, err = run("ik", stdin=("[" * 100_000 + "\n" + HOME_POSE + "\n").encode())
    assert rc == 1 and err == ""
    first, second = json_lines(out)
    assert first == {"error": "line 1: not valid JSON: nested too deeply"}
    assert second["ok"] is True


def test_deep_but_parseable_nesting_in_a_value_is_named_briefly():
    rc, out, err = run("modes", json.dumps({"lengths": [[[[[[[[0]]]]]]]]}), "[" * 500 + "]" * 500)
    assert rc == 1 and err == ""
    first, second = json_lines(out)
    assert first["error"].startswith("line 1: 'lengths' must be a list of 6 numbers")
    assert second["error"] == "line 2: expected a JSON object, got an array"


@pytest.mark.parametrize("io_encoding", [None, "utf-8:strict"])
def test_a_non_utf8_stdin_line_is_that_lines_error_whatever_the_locale(io_encoding):
    env = dict(os.environ)
    if io_encoding:
        env["PYTHONIOENCODING"] = io_encoding
    rc, out, err = run("ik", stdin=b'{"pose": "\xff\xfe"}\n' + HOME_POSE.encode() + b"\n", env=env)
    assert rc == 1 and err == ""
    first, second = json_lines(out)
    assert first["error"] == "line 1: not UTF-8 text (byte 10: invalid start byte)"
    assert second["ok"] is True


def test_numbers_beyond_the_float_range_unknown_and_missing_keys():
    lines = [json.dumps({"pose": [0, 0, 0.25, 0, 0, 0], "guess": [0] * 6}), "{}",
             '{"lengths": [1e400, 0.25, 0.25, 0.15, 0.15, 0.15]}', '{"pose": [NaN, 0, 0.25, 0, 0, 0]}']
    rc, out, err = run("ik", stdin="\n".join(lines).encode())
    assert rc == 1 and err == ""
    replies = [r["error"] for r in json_lines(out)]
    assert replies[0] == "line 1: unknown key(s) 'guess' (known: 'pose')"
    assert replies[1] == "line 2: missing key 'pose'"
    assert replies[2] == "line 3: number 1e400 is beyond the float range"
    assert replies[3] == "line 4: 'pose'[0] must be a finite number, got NaN"


# --- a bad --config: one line on stderr before any line is read, exit 2 -----------------------

@pytest.mark.parametrize("command", ["ik", "fk", "modes", "geometry"])
def test_a_non_utf8_config_is_one_line(tmp_path, command):
    cfg = tmp_path / "latin1.yaml"
    cfg.write_bytes("geometry:\n  base_radius: 0.2  # r\xe9glage\n".encode("latin-1"))
    args = [command, "--config", str(cfg)] + ([HOME_POSE] if command != "geometry" else [])
    rc, out, err = run(*args)
    assert rc == 2 and out == ""
    assert_one_line_error(err, command, str(cfg), "not UTF-8 text")


@pytest.mark.parametrize("args", [["geometry"], ["demo", "--kinematics"], ["ik", HOME_POSE]])
def test_a_missing_config_is_one_line(tmp_path, args):
    rc, out, err = run(*args, "--config", "missing.yaml", cwd=tmp_path)
    assert rc == 2 and out == ""
    assert_one_line_error(err, args[0], "cannot read configuration missing.yaml: No such file or directory")


def test_a_yaml_syntax_error_and_an_oversized_number_in_a_config_are_one_line(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("geometry: [1, 2\nlimits: {\n")
    rc, _, err = run("geometry", "--config", str(broken))
    assert rc == 2
    assert_one_line_error(err, "geometry", str(broken), "not valid YAML", "line 2")
    huge = tmp_path / "huge.yaml"
    huge.write_text("geometry:\n  home_height: 1" + "0" * 400 + "\n")
    rc, _, err = run("geometry", "--config", str(huge))
    assert rc == 2
    assert_one_line_error(err, "geometry", "geometry.home_height: must be finite, got an integer of 401 digits")


def test_demo_refuses_options_of_the_other_mode():
    rc, out, err = run("demo", "--config", "config/hexapod.yaml")
    assert rc == 2 and out == ""
    assert_one_line_error(err, "demo", "--config is the hexapod of --kinematics")
    rc, out, err = run("demo", "--kinematics", "--no-record")
    assert rc == 2 and out == ""
    assert_one_line_error(err, "demo", "--no-record and --record-dir are for the surface run")


def test_surface_run_refuses_no_realtime_with_a_deployment_file():
    # the file's realtime: section says its priorities; the option must not be silently dropped
    rc, out, err = run("surface", "run", "--deployment", "config/deployment_socketcan.yaml", "--no-realtime")
    assert rc == 2 and out == "" and "Traceback" not in err and err.count("\n") == 1
    assert err.startswith("surface run: --no-realtime is for the simulated deployment"), err


# --- analyze: arguments checked before minutes of computing ----------------------------------

def test_analyze_out_under_a_regular_file_is_one_line(tmp_path):
    regular = tmp_path / "somefile"
    regular.write_text("")
    rc, out, err = run("analyze", "--out", str(regular / "sub"))
    assert rc == 2 and out == ""
    assert_one_line_error(err, "analyze", f"--out {regular / 'sub'}: cannot create the directory: Not a directory")
    rc, out, err = run("analyze", "--out", str(regular))
    assert rc == 2 and out == ""
    assert_one_line_error(err, "analyze", "cannot create the directory: File exists")


def test_analyze_negative_seed_is_one_line(tmp_path):
    rc, out, err = run("analyze", "--seed", "-1", "--out", str(tmp_path / "report"))
    assert rc == 2 and out == ""
    assert_one_line_error(err, "analyze", "seed must be an integer >= 0, got -1")
    assert not (tmp_path / "report").exists()  # refused before anything was written


def test_analyze_sample_counts_are_bounded(tmp_path):
    cfg = tmp_path / "analysis.yaml"
    cfg.write_text("error:\n  samples: 1000000000000\n")
    rc, _, err = run("analyze", "--config", str(cfg), "--out", str(tmp_path / "report"))
    assert rc == 2
    assert_one_line_error(err, "analyze", str(cfg), "error.samples must be in 1000..10000000")


# --- pub-pose: its errors on stderr, before rclpy starts ---------------------------------------

@pytest.mark.parametrize(("args", "needle"), [
    (["0", "0"], "give X Y Z or X Y Z ROLL PITCH YAW, got 2 value(s)"),
    (["1e400", "0", "0"], "every value must be finite"),
    (["0", "0", "0.25", "--namespace", "bad name!"], "--namespace 'bad name!': gives no valid topic"),
    (["0", "0", "0.25", "--namespace", "//x"], "repeated '/'"),
    (["0", "0", "0.25", "--wait", "nan"], "--wait must be a number of seconds >= 0"),
])
def test_pub_pose_errors_are_one_line_on_stderr(args, needle):
    rc, out, err = run("pub-pose", *args, env=ros_env())
    assert rc == 2 and out == ""
    assert_one_line_error(err, "pub-pose", needle)


# --- the net in main(): Ctrl-C, internal errors, a reader gone ---------------------------------

def test_ctrl_c_while_reading_stdin_is_one_line_and_130(processes):
    proc = processes.hexapod_ros("ik", stdin=subprocess.PIPE)
    proc.stdin.write(HOME_POSE + "\n")
    proc.stdin.flush()
    assert json.loads(proc.stdout.readline())["ok"] is True  # it is in its read loop now
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C: the whole group
    assert proc.wait(60) == 130
    assert proc.stderr.read() == "hexapod-ros ik: interrupted\n"


def _numpy_loaded(pid: int) -> bool:
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.ros
def test_ctrl_c_during_start_up_is_one_line(processes):
    # numpy is first imported while main() builds the parser: from then on the Ctrl-C lands in
    # start-up (subcommand imports, rclpy) or in pub-pose's wait for a subscriber that never comes
    proc = processes.hexapod_ros("pub-pose", "0", "0", "0.25", "--namespace", "/nobody_at_all", "--wait", "120")
    assert wait_for(lambda: _numpy_loaded(proc.pid) or proc.poll() is not None, 60, interval=0.005)
    os.killpg(proc.pid, signal.SIGINT)
    # 130, or SIGINT itself when the Ctrl-C landed inside a C extension's initialisation (CPython
    # then re-raises the signal at exit after the line is written): the shell shows 130 for both
    assert proc.wait(60) in (130, -signal.SIGINT)
    err = proc.stderr.read()
    assert "Traceback" not in err and err.count("\n") == 1
    assert err.startswith("hexapod-ros pub-pose: ") and err.endswith("interrupted\n")


def test_an_unexpected_exception_is_one_line_and_70():
    # a real bug, simulated: geometry's handler divides by zero (main() and its parser are the real ones)
    code = ("import sys; from hexapod_ros.cli import geometry, main; geometry.run = lambda args: 1 / 0; "
            "sys.exit(main.main())")
    proc = subprocess.run([sys.executable, "-c", code, "geometry"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 70 and proc.stdout == ""
    assert proc.stderr == "hexapod-ros geometry: internal error: ZeroDivisionError: division by zero\n"


@pytest.mark.parametrize("args", [["geometry"], ["demo", "--kinematics"], ["--help"], ["ik", "--help"],
                                  ["ik", *[HOME_POSE] * 2000]])
def test_a_reader_gone_is_quiet(args):
    read_end, write_end = os.pipe()
    os.close(read_end)  # `| head -0`: every write to stdout fails with EPIPE
    try:
        proc = subprocess.run([*CLI, *args], stdin=subprocess.DEVNULL, stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 0 and proc.stderr == ""


# --- reason texts: numbers of bounded width ----------------------------------------------------

def test_reason_texts_of_a_1e300_pose_have_bounded_numbers():
    from hexapod_ros.kinematics import Hexapod
    from hexapod_ros.kinematics.limits import format_number
    from hexapod_ros.motion.pose_commander import describe_pose

    assert format_number(0.0123456) == "0.0123" and format_number(-25, signed=True) == "-25.0000"
    assert format_number(1e303, signed=True) == "+1e+303" and format_number(math.inf) == "inf"
    hexapod = Hexapod.from_config()
    pose = [1e300, 0, 0.25, 1e300, 0, 0]
    text = describe_pose(pose)
    assert text.startswith("x=1e+303 mm y=0.0000 mm z=250.0000 mm roll=5.72958e+301 deg")
    violations = hexapod.check(pose)
    assert violations and all(len(v.describe()) < 100 for v in violations)


def test_ik_far_outside_reports_bounded_violation_texts():
    rc, out, _ = run("ik", json.dumps({"pose": [3000.0, 0, 0.25, 0, 0, 0]}))
    (reply,) = json_lines(out)
    assert rc == 0 and reply["ok"] is False
    texts = [v["text"] for v in reply["violations"]]
    assert texts and all(len(t) < 100 for t in texts)
    assert any("e+06 mm" in t for t in texts)  # 3e6 mm as %.6g, not 3000000.0000


def test_a_full_disk_on_stdout_and_closed_streams_are_one_line():
    with open("/dev/full", "w") as full:
        proc = subprocess.run([*CLI, "geometry"], stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 1
    assert_one_line_error(proc.stderr, "geometry", "cannot write to stdout: No space left on device")
    # started with stdin closed: ik has nothing to read
    proc = subprocess.run([*CLI, "ik"], stdin=subprocess.PIPE, capture_output=True, text=True, timeout=120,
                          preexec_fn=lambda: os.close(0))
    assert proc.returncode == 2 and proc.stdout == ""
    assert_one_line_error(proc.stderr, "ik", "stdin is closed")
    # started with stderr closed: the error goes nowhere, and not onto stdout
    proc = subprocess.run([*CLI, "geometry", "--config", "missing.yaml"], capture_output=True,
                          text=True, timeout=120, preexec_fn=lambda: os.close(2))
    assert proc.returncode == 2 and proc.stdout == ""
