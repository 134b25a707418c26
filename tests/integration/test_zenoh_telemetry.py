"""ZenohTelemetry seen by an outside zenoh client over loopback TCP (127.0.0.1, free ports).

The vehicle side is a ``ZenohTelemetry`` in peer mode listening on a free port; the outside
world is a plain zenoh session in client mode connected to that endpoint with multicast
scouting off, like a ground station on the robot's network. Every wait has a deadline.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fplir_companion.cli.main import main as cli_main
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import ZenohConfig
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.telemetry.plan import plan_payload
from fplir_companion.telemetry.publisher import QueueOptions, ZenohTelemetry
from tests.integration.waits import wait_until_blocking
from tests.integration.zenoh_helpers import free_endpoint, peer_config, publish_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(30)]

VEHICLE = "itest1"


def client_session(endpoint: str) -> Any:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def telemetry(endpoint: str) -> Iterator[ZenohTelemetry]:
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    yield tel
    tel.close()


class Inbox:
    """Samples and liveliness changes received by the outside session."""

    def __init__(self) -> None:
        self.samples: dict[str, list[dict[str, Any]]] = {}
        self.alive: queue.Queue[tuple[str, bool]] = queue.Queue()
        self.lock = threading.Lock()

    def on_sample(self, sample: Any) -> None:
        with self.lock:
            self.samples.setdefault(str(sample.key_expr), []).append(
                json.loads(sample.payload.to_bytes().decode("utf-8"))
            )

    def on_alive(self, sample: Any) -> None:
        self.alive.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def count(self, key: str) -> int:
        with self.lock:
            return len(self.samples.get(key, []))

    def get(self, key: str) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.samples.get(key, []))


STATE = {
    "pos_ned_m": [0.1, 5.0, -2.0],
    "vel_ned_m_s": [0.2, 0.0, 0.0],
    "attitude_rad": [0.0, 0.01, 0.0],
    "mode": "GUIDED",
    "armed": True,
    "phase": "cruise",
}
GUIDANCE = {
    "segment": 1,
    "proj_ned_m": [0.1, 5.0, -2.0],
    "los_ned_m": [0.6, 5.0, -2.0],
    "d_e_m": 0.04,
    "h_e_m": -0.01,
    "psi_e_rad": 0.02,
    "gamma_e_rad": 0.0,
    "acceptance_radius_m": 0.6,
    "dist_to_wp_m": 3.2,
    "vel_sp_ned_m_s": [0.2, -0.01, 0.0],
    "accel_sp_ned_m_s2": [0.0, 0.0, 0.0],
    "yaw_sp_rad": 0.0,
}


def test_outside_client_sees_everything(telemetry: ZenohTelemetry, endpoint: str) -> None:
    inbox = Inbox()
    session = client_session(endpoint)
    try:
        subs = [
            session.declare_subscriber(f"fplir/*/{kind}", inbox.on_sample)
            for kind in ("state", "guidance", "events")
        ]
        live = session.liveliness().declare_subscriber(
            "fplir/*/alive", inbox.on_alive, history=True
        )
        assert inbox.alive.get(timeout=5.0) == (f"fplir/{VEHICLE}/alive", True)

        # Publish until the subscriptions have reached the vehicle (declarations propagate
        # asynchronously), then a burst that must arrive complete and in order.
        def one_of_each() -> bool:
            telemetry.publish_state({"t_s": 0.0, **STATE})
            telemetry.publish_guidance({"t_s": 0.0, **GUIDANCE})
            telemetry.publish_event({"t_s": 0.0, "event": "phase", "detail": "cruise"})
            return all(
                inbox.count(f"fplir/{VEHICLE}/{k}") > 0 for k in ("state", "guidance", "events")
            )

        wait_until_blocking(one_of_each, 5.0, "one sample of each kind", poll_s=0.05)
        burst = 200
        for i in range(1, burst + 1):
            telemetry.publish_state({"t_s": 0.05 * i, **STATE})
        key_state = f"fplir/{VEHICLE}/state"

        def burst_times() -> list[float]:
            # t_s = 0 marks the samples of the warm-up loop above; some may still be in flight.
            return [m["t_s"] for m in inbox.get(key_state) if m["t_s"] > 0.0]

        wait_until_blocking(lambda: len(burst_times()) >= burst, 5.0, "the whole burst")
        assert burst_times() == pytest.approx([0.05 * i for i in range(1, burst + 1)])

        state = inbox.get(key_state)[-1]
        assert state == {"t_s": pytest.approx(10.0), **STATE, "vehicle_id": VEHICLE}
        guid = inbox.get(f"fplir/{VEHICLE}/guidance")[0]
        assert guid == {"t_s": 0.0, **GUIDANCE, "vehicle_id": VEHICLE}
        event = inbox.get(f"fplir/{VEHICLE}/events")[0]
        assert event == {"t_s": 0.0, "event": "phase", "detail": "cruise", "vehicle_id": VEHICLE}

        telemetry.set_status({"t_s": 10.0, "phase": "cruise", "segment": 1, "link_age_s": 0.05})
        replies = list(session.get(f"fplir/{VEHICLE}/status", timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None
        assert str(replies[0].ok.key_expr) == f"fplir/{VEHICLE}/status"
        status = json.loads(replies[0].ok.payload.to_bytes().decode("utf-8"))
        assert (status["vehicle_id"], status["t_s"], status["phase"]) == (VEHICLE, 10.0, "cruise")
        assert status["telemetry"]["published"] >= burst + 3
        assert status["telemetry"]["connected"] == 1

        telemetry.close()
        assert inbox.alive.get(timeout=5.0) == (f"fplir/{VEHICLE}/alive", False)
        stats = telemetry.stats()
        assert stats["dropped"] == 0 and stats["errors"] == 0
        del subs, live
    finally:
        session.close()


def test_plan_queryable_answers_the_last_plan_and_its_event_announces_it(
    endpoint: str, telemetry: ZenohTelemetry
) -> None:
    session = client_session(endpoint)
    inbox = Inbox()
    try:
        sub = session.declare_subscriber(f"fplir/{VEHICLE}/events", inbox.on_sample)
        # No plan yet: the query ends without a reply (at once: the queryable finalises it).
        assert [r for r in session.get(f"fplir/{VEHICLE}/plan", timeout=5.0) if r.ok] == []
        path = WaypointPath("two", ((0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (4.0, 3.0, -2.0)))
        wire = Conductor("W", ((0.0, 2.0, -2.0), (4.0, 2.0, -2.0)))
        telemetry.set_plan(plan_payload(path, (wire,), VEHICLE, 7.5))
        replies = [r for r in session.get(f"fplir/{VEHICLE}/plan", timeout=5.0) if r.ok]
        assert len(replies) == 1
        assert str(replies[0].ok.key_expr) == f"fplir/{VEHICLE}/plan"
        plan = json.loads(replies[0].ok.payload.to_bytes().decode("utf-8"))
        assert plan["vehicle_id"] == VEHICLE and plan["t_s"] == 7.5
        assert plan["path"]["waypoints_ned_m"] == [
            [0.0, 0.0, -2.0],
            [4.0, 0.0, -2.0],
            [4.0, 3.0, -2.0],
        ]
        assert plan["path"]["labels"] == ["start", "a", "end"]
        assert [c["name"] for c in plan["conductors"]] == ["W"]
        key = f"fplir/{VEHICLE}/events"
        wait_until_blocking(lambda: inbox.count(key) > 0, 5.0, "the plan event")
        event = inbox.get(key)[0]
        assert (event["event"], event["t_s"]) == ("plan", 7.5)
        assert event["detail"] == "two: 3 waypoints, 1 conductors, 0 towers"
        del sub
    finally:
        session.close()


def test_dead_endpoint_never_blocks_nor_raises() -> None:
    dead = free_endpoint()  # nothing listens there
    opts = QueueOptions(capacity=500, retry_initial_s=0.05, retry_max_s=0.2)
    cfg = ZenohConfig(mode="client", listen=(), connect=(dead,), multicast_scouting=False)
    tel = ZenohTelemetry.open(cfg, "ghost", opts)
    try:
        n = 10_000
        worst_s = 0.0
        for i in range(n):
            t0 = time.perf_counter()
            tel.publish_state({"t_s": 0.01 * i, **STATE})
            worst_s = max(worst_s, time.perf_counter() - t0)
        st = tel.stats()
        # Nothing sent, the newest `capacity` kept, every other one dropped and counted.
        assert (st["published"], st["connected"]) == (0, 0), f"worst call {worst_s * 1e3:.2f} ms"
        assert (st["queued"], st["dropped"]) == (opts.capacity, n - opts.capacity)
        assert st["errors"] >= 1  # the failed connection attempts
    finally:
        tel.close()
    st = tel.stats()
    assert (st["queued"], st["dropped"]) == (0, n)


def test_router_appearing_later_gets_the_telemetry() -> None:
    endpoint = free_endpoint()
    opts = QueueOptions(capacity=50, retry_initial_s=0.05, retry_max_s=0.2)
    cfg = ZenohConfig(mode="client", listen=(), connect=(endpoint,), multicast_scouting=False)
    tel = ZenohTelemetry.open(cfg, "late", opts)
    router_conf = zenoh.Config()
    router_conf.insert_json5("mode", '"router"')
    router_conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    router_conf.insert_json5("scouting/multicast/enabled", "false")
    inbox = Inbox()
    router: Any = zenoh.open(router_conf)
    try:
        sub = router.declare_subscriber("fplir/late/state", inbox.on_sample)
        wait_until_blocking(lambda: tel.stats()["connected"] == 1, 5.0, "the session")

        def publish_and_check() -> bool:
            tel.publish_state({"t_s": 1.0, **STATE})
            return inbox.count("fplir/late/state") > 0

        wait_until_blocking(publish_and_check, 5.0, "a sample through", poll_s=0.05)
        assert tel.stats()["connected"] == 1
        assert inbox.count("fplir/late/state") >= 1
        del sub
    finally:
        tel.close()
        router.close()


def test_port_in_use_is_a_config_error(telemetry: ZenohTelemetry, endpoint: str) -> None:
    with pytest.raises(ConfigError, match=r"\[zenoh\]: listen: .*already in use"):
        ZenohTelemetry.open(peer_config(endpoint), "second")


def test_watch_once_json(
    telemetry: ZenohTelemetry,
    endpoint: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    stop = threading.Event()
    flyer = publish_until(telemetry, stop, STATE, GUIDANCE)
    record = tmp_path / "flight.jsonl"
    try:
        argv = ["watch", "--connect", endpoint, "--once", "--json", "--timeout", "10"]
        rc = cli_main([*argv, "--record", str(record)])
    finally:
        stop.set()
        flyer.join(5.0)
    assert rc == 0
    snap = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    row = snap["vehicles"][VEHICLE]
    assert row["alive"] is True
    assert (row["mode"], row["phase"], row["armed"]) == ("GUIDED", "cruise", True)
    assert row["speed_m_s"] == pytest.approx(0.2)
    assert row["link_age_s"] is not None and row["link_age_s"] < 5.0
    lines = [json.loads(x) for x in record.read_text(encoding="utf-8").splitlines()]
    keys = {x["key"] for x in lines}
    assert f"fplir/{VEHICLE}/state" in keys and f"fplir/{VEHICLE}/alive" in keys
    assert cli_main(["plot", str(record), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / f"flight-{VEHICLE}.png").stat().st_size > 0


def test_watch_bad_endpoint_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    # A dead endpoint is waited for (tests/integration/test_watch_waits.py); a wrong one is a
    # usage error.
    bad = "tcp/127.0.0.1:99999"
    assert cli_main(["watch", "--connect", bad, "--once"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "connect[0]" in err[0] and "99999" in err[0]
