"""The executor's command rules against clocks and runs (review of the robot's command surface): a
command stamped in the future, a client coming back with a lower epoch, and the log lines that say
why a command was ignored."""

from __future__ import annotations

import logging

import pytest

from services.robot_side.executor import Executor, ExecutorConfig
from shared.schemas import ActionCommand

T0 = 1_700_000_000.0
EPOCH_MS = 1_700_000_000_000  # a client's epoch = its start time in ms, as docs/protocol.md shows


class Script:
    """An executor on a fast sim whose clock is T0 + sim time."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.ex = Executor(sim, ExecutorConfig(session="t"), clock=lambda: T0 + sim.sim_time)

    def send(
        self, action: str, cid: int, epoch: int, origin: str = "client", ahead: float = 0.0, ttl: float = 0.5
    ) -> str:
        cmd = ActionCommand(
            session="t",
            command_id=cid,
            action=action,
            issued_time=self.ex.clock() + ahead,
            ttl_s=ttl,
            epoch=epoch,
            origin=origin,
        )
        # on the channel its origin sends on: the console's operator/control, else robot/command
        return (self.ex.on_control if origin == "operator" else self.ex.on_command)(cmd)

    def stream(self, action: str, ids: range, epoch: int, origin: str = "client") -> list[str]:
        """Send `action` at 10 Hz with these ids, ticking the sim in between."""
        verdicts = []
        for cid in ids:
            verdicts.append(self.send(action, cid, epoch, origin))
            self.ex.tick(steps=24)  # 0.1 s at 240 Hz
        return verdicts


@pytest.fixture
def script(sim) -> Script:
    return Script(sim)


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


# ------------------------------------------------------------------ issued in the future


def test_a_command_stamped_in_the_future_is_refused(script, caplog) -> None:
    """One stab issued 3600 s ahead with ttl 0.5 was executed: `now - issued > ttl` never holds."""
    caplog.set_level(logging.WARNING, logger="services.robot_side.executor")
    assert script.send("stab", 1, EPOCH_MS, ahead=3600.0) == "future"
    assert script.ex.desired is None and script.ex.counters["future"] == 1
    assert script.ex.last_id == -1 and not script.ex.armed
    assert any("3600.000 s in the future" in m for m in _warnings(caplog))
    # the id was not used up: the same id, stamped right, is applied
    assert script.send("stab", 1, EPOCH_MS) == "applied" and script.ex.desired == "stab"


def test_a_skew_within_the_ttl_is_tolerated(script) -> None:
    """The same allowance as for age: a clock up to ttl_s ahead still works."""
    assert script.send("cut", 0, EPOCH_MS, ahead=0.4, ttl=0.5) == "applied"
    assert script.send("cut", 1, EPOCH_MS, ahead=0.6, ttl=0.5) == "future"


def test_an_operator_stop_from_the_future_is_still_obeyed(script) -> None:
    script.stream("cut", range(3), 1, origin="recognizer")
    cmd = ActionCommand(
        session="t",
        command_id=0,
        action="stop",
        issued_time=script.ex.clock() + 60,
        ttl_s=2.0,
        origin="operator",
        epoch=3,
    )
    assert script.ex.on_control(cmd) == "control" and script.ex.operator_stopped


# ------------------------------------------------------------------ a lost run of any origin is replaced


def test_a_client_back_with_a_lower_epoch_is_followed_once_its_run_is_lost(script, caplog) -> None:
    """A client that ran with epoch = time in ms and came back with epoch 0 was locked out for the
    robot's lifetime ('old_epoch': 30 under the watchdog), and nothing said so in the log."""
    caplog.set_level(logging.INFO, logger="services.robot_side.executor")
    ex = script.ex
    assert set(script.stream("stab", range(10), EPOCH_MS)) == {"applied"}
    # while that run is alive a lower epoch is refused, and the log says why
    assert script.send("cut", 0, 0) == "old_epoch"
    assert any(
        f"of epoch 0 ignored: the client run of epoch {EPOCH_MS} is alive" in m for m in _warnings(caplog)
    )
    for _ in range(15):
        ex.tick(steps=24)  # 1.5 s of silence: the watchdog trips
    assert ex.tripped and ex.mode == "watchdog"
    assert script.stream("cut", range(3), 0) == ["applied"] * 3
    assert ex.desired == "cut" and not ex.tripped and ex.counters["old_epoch"] == 1
    assert any("new client epoch 0" in r.getMessage() and "lost" in r.getMessage() for r in caplog.records)


def test_a_lost_client_run_is_replaced_while_the_recognizer_keeps_the_watchdog_fed(script) -> None:
    """The rule is per origin: the recognizer's commands keep the robot armed, yet the client's own
    run went silent and a new one of it (a lower epoch) is followed."""
    assert script.send("hold", 0, EPOCH_MS) == "applied"
    script.stream("hold", range(20), 5, origin="recognizer")  # 2 s with no client command
    assert not script.ex.tripped
    assert script.send("hold", 0, 0) == "applied"


def test_a_stale_duplicate_of_an_older_epoch_is_refused_while_the_run_is_alive(script) -> None:
    """Generalising the lost-run rule must not let an older run's delayed command in: the run
    followed re-sends at its rate, so it is never silent for watchdog_s."""
    script.stream("cut", range(5), 2000, origin="recognizer")
    assert script.send("stab", 99, 1000, origin="recognizer") == "old_epoch"
    script.stream("cut", range(5, 30), 2000, origin="recognizer")  # 2.5 s, alive throughout
    assert script.send("stab", 99, 1000, origin="recognizer") == "old_epoch"
    assert script.ex.desired == "cut"


def test_a_stale_command_of_a_lower_epoch_does_not_switch_runs(script) -> None:
    """Only an applied command moves an origin's track to another epoch."""
    script.stream("cut", range(3), 2000)
    for _ in range(15):
        script.ex.tick(steps=24)
    assert script.send("stab", 0, 10, ahead=-5.0) == "stale"
    assert script.ex._tracks["client"].epoch == 2000


def test_an_old_consoles_resume_never_releases_a_stop_however_long_it_was_quiet(script) -> None:
    """The operator's console is exempt from the lost-run rule: its resume releases a latched stop."""
    script.stream("cut", range(3), 1, origin="recognizer")
    assert script.send("stop", 0, 2000, origin="operator") == "control"
    script.stream("hold", range(3, 33), 1, origin="recognizer")  # 3 s: the console was silent
    assert script.send("resume", 9, 1000, origin="operator") == "old_epoch"
    assert script.ex.operator_stopped


# ------------------------------------------------------------------ the log says why


def test_ignored_commands_are_logged_once_per_kind_naming_epochs_and_ids(script, caplog) -> None:
    caplog.set_level(logging.WARNING, logger="services.robot_side.executor")
    script.stream("cut", range(5), 7)
    assert script.send("cut", 4, 7) == "duplicate"
    assert script.send("cut", 2, 7) == "out_of_order"
    assert script.send("cut", 1, 7) == "out_of_order"  # rate-limited: counted, not logged again
    assert script.send("cut", 9, 3) == "old_epoch"
    logs = _warnings(caplog)
    assert any("command 4 (cut) of epoch 7 ignored as duplicate" in m and "last applied 4" in m for m in logs)
    assert sum("as out_of_order" in m for m in logs) == 1
    assert any("command 9 (cut) of epoch 3 ignored: the client run of epoch 7 is alive" in m for m in logs)
    c = script.ex.counters
    assert (c["duplicate"], c["out_of_order"], c["old_epoch"]) == (1, 2, 1)


def test_the_consoles_repeated_resume_is_not_a_warning(script, caplog) -> None:
    """The console sends each control three times with one id: the repeats are expected."""
    caplog.set_level(logging.WARNING, logger="services.robot_side.executor")
    for verdict in ("control", "duplicate", "duplicate"):
        assert script.send("resume", 0, 5, origin="operator") == verdict
    assert not any("duplicate" in m for m in _warnings(caplog))
