"""A token-authenticated Ray cluster set up as the README says, on loopback: the head, a driver, the refusals.

``ray start --head`` without a token is refused (Ray 2.61 has token auth on
by default); ``ray get-auth-token --generate`` makes the head's token, then
``ray start --head`` runs on a free loopback port with one CPU
and no dashboard, and ``eurobot_gym.ray_cluster.connect(address=...)`` attaches to
it with the token in RAY_AUTH_TOKEN and runs a task. Without the token, with a
wrong one, or with RAY_AUTH_MODE=disabled, ``connect`` fails with
ClusterAuthError, through the GCS port and through Ray Client (``ray://``):
one line saying what to set, without the token.

Everything Ray runs here is in subprocesses with their own HOME (so no
~/.ray/auth_token of this machine is read or written) and their own temp
dir; the head is ``ray start --block``, stopped by a signal to its own
process group, not ``ray stop`` (which would stop every Ray on the machine,
the other scale tests' in-process instance included). Skipped when Ray is
not installed, like the other scale tests.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

if os.environ.get("EUROBOT_REQUIRE_RAY"):  # make test-scale: a missing Ray is a failure, not a skip
    import ray  # noqa: F401
pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[2]
# on the worker that runs the other Ray tests (make test-scale: --dist loadgroup): two Ray instances at once
# on two cores would slow both
pytestmark = pytest.mark.xdist_group("ray")

DRIVER = textwrap.dedent("""
    import json, sys
    from eurobot_gym.ray_cluster import ClusterAuthError, connect
    try:
        connect(address=sys.argv[1])
    except ClusterAuthError as err:
        print(json.dumps({"auth_error": str(err)}))
        sys.exit(3)
    import ray

    @ray.remote(num_cpus=1)
    def add(a, b):
        return a + b

    print(json.dumps({"sum": ray.get(add.remote(20, 22), timeout=60), "cpus": ray.cluster_resources().get("CPU")}))
    ray.shutdown()
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_cli() -> list[str]:
    """The ``ray`` command of this interpreter's environment (it need not be on PATH)."""
    exe = Path(sys.executable).with_name("ray")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "ray.scripts.scripts"]


def base_env(home: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # no token nor address of the caller's
    env.update(HOME=str(home), RAY_USAGE_STATS_ENABLED="0",
               # Ray advertises the machine's network address even for --node-ip-address=127.0.0.1: with this
               # (its switch for single-node Ray) the node is 127.0.0.1 and every port binds to loopback only
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    return env


def run_driver(address: str, env: dict[str, str]) -> tuple[int, dict, str]:
    proc = subprocess.run([sys.executable, "-c", DRIVER, address], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    return proc.returncode, (json.loads(lines[-1]) if lines else {}), proc.stdout + proc.stderr


def head_logs(temp_dir: Path) -> str:
    """The tails of the head's error logs, for a failure's message."""
    out = []
    for path in sorted((temp_dir / "session_latest" / "logs").glob("*.err")):
        text = path.read_text(errors="replace").strip()
        if text:
            out.append(f"--- {path.name}\n" + "\n".join(text.splitlines()[-15:]))
    return "\n" + "\n".join(out)


def stop_head(head: subprocess.Popen) -> None:
    """SIGTERM to ``ray start --block`` (it then stops its node), SIGKILL to its process group if anything lingers."""
    if head.poll() is None:
        head.terminate()
        try:
            head.wait(timeout=40)
        except subprocess.TimeoutExpired:
            pass
    try:  # whatever of its node is left (they share its process group: start_new_session)
        os.killpg(head.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    head.wait(timeout=10)


@pytest.mark.slow
def test_a_token_authenticated_cluster_takes_the_token_and_refuses_without_it():
    start = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="eurobot-ray-"))  # short: Ray's socket paths live under it
    head_home, driver_home = work / "head-home", work / "driver-home"
    head_home.mkdir()
    driver_home.mkdir()
    head, log = None, open(work / "head.log", "w")
    try:
        # Ray 2.61 (token auth by default) refuses to start a head that has no token: the failure
        refused = subprocess.Popen(ray_cli() + ["start", "--head", f"--port={free_port()}", "--num-cpus=1",
                                                "--include-dashboard=false", f"--temp-dir={work / 'refused'}"],
                                   env=base_env(head_home), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True, start_new_session=True)
        said = refused.communicate(timeout=60)[0]
        if refused.returncode == 0:  # it started after all: stop it before failing
            stop_head(refused)
        assert refused.returncode != 0 and "ray get-auth-token --generate" in said, said

        # the head's token: `ray get-auth-token --generate` writes ~/.ray/auth_token (mode 600) and prints it
        gen = subprocess.run(ray_cli() + ["get-auth-token", "--generate"], env=base_env(head_home),
                             capture_output=True, text=True, timeout=60)
        assert gen.returncode == 0, gen.stderr
        token = gen.stdout.strip()
        token_file = head_home / ".ray" / "auth_token"
        assert token and token_file.read_text().strip() == token
        assert token_file.stat().st_mode & 0o077 == 0

        port, client_port = free_port(), free_port()
        head_env = {**base_env(head_home), "RAY_AUTH_MODE": "token"}
        head = subprocess.Popen(
            ray_cli() + ["start", "--head", "--block", f"--port={port}", f"--ray-client-server-port={client_port}",
                         "--num-cpus=1", "--include-dashboard=false", f"--temp-dir={work / 'ray'}"],
            env=head_env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 60
        while "Ray runtime started" not in (work / "head.log").read_text():
            assert head.poll() is None, "ray start --head exited:\n" + (work / "head.log").read_text()
            assert time.monotonic() < deadline, "ray start --head did not start:\n" + (work / "head.log").read_text()
            time.sleep(0.2)

        address, client = f"127.0.0.1:{port}", f"ray://127.0.0.1:{client_port}"
        with_token = {**base_env(driver_home), "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token}
        rc, out, text = run_driver(address, with_token)
        assert rc == 0 and out == {"sum": 42, "cpus": 1.0}, text + head_logs(work / "ray")
        assert token not in text  # neither connect's log line nor Ray's output holds the token
        # (a Ray Client driver with the token works too, by hand; it is not run here: Ray 2.61's client
        # server fails to start its per-driver server about one time in three on this machine, token or not)

        wrong = "0" * len(token)
        no_token = {**base_env(driver_home), "RAY_AUTH_MODE": "token"}
        has_none, rejected = "has none", "rejected this process's auth token (from RAY_AUTH_TOKEN)"
        cases = {
            "none": (address, no_token, has_none),
            "wrong": (address, {**with_token, "RAY_AUTH_TOKEN": wrong}, rejected),
            "disabled": (address, {**no_token, "RAY_AUTH_MODE": "disabled"}, "RAY_AUTH_MODE is 'disabled'"),
            "client, none": (client, no_token, has_none),
            "client, wrong": (client, {**with_token, "RAY_AUTH_TOKEN": wrong}, rejected),
        }
        for name, (addr, env, expected) in cases.items():
            rc, out, text = run_driver(addr, env)
            assert rc == 3, f"{name}: {text}"
            message = out["auth_error"]
            assert "\n" not in message and message.startswith(f"the Ray cluster at {addr}"), message
            assert expected in message, message
            assert "RAY_AUTH_MODE=token" in message and "RAY_AUTH_TOKEN" in message and "ray get-auth-token" in message
            assert token not in text and wrong not in text, name
            assert "Traceback" not in text, text
        assert not (driver_home / ".ray").exists(), "a driver made a token of its own"
    finally:
        if head is not None:
            stop_head(head)
        log.close()
        shutil.rmtree(work, ignore_errors=True)
    assert head.returncode is not None
    assert time.monotonic() - start < 90
