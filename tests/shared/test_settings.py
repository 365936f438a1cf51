"""Settings precedence (defaults < TOML < env < CLI), validation errors and --help text."""

from __future__ import annotations

import argparse

import pytest

from shared.settings import (
    NetworkSettings,
    SettingsError,
    add_config_argument,
    add_settings_arguments,
    load_settings,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_config_argument(p)
    add_settings_arguments(p, NetworkSettings, "network")
    return p


def test_defaults_run_on_loopback(monkeypatch) -> None:
    for var in ("TELEOP_NET_CONNECT", "TELEOP_NET_SESSION_ID"):
        monkeypatch.delenv(var, raising=False)
    s = load_settings(NetworkSettings, _parser().parse_args([]))
    assert s.connect == ["tcp/127.0.0.1:7447"] and s.mode == "client" and not s.multicast_scouting


def test_precedence_toml_env_cli(tmp_path, monkeypatch) -> None:
    cfg = tmp_path / "teleop.toml"
    cfg.write_text('[network]\nsession_id = "fromtoml"\nheartbeat_hz = 4.0\nconnect = ["tcp/127.0.0.1:1"]\n')
    args = _parser().parse_args(["--config", str(cfg)])
    s = load_settings(NetworkSettings, args)
    assert (s.session_id, s.heartbeat_hz) == ("fromtoml", 4.0)
    monkeypatch.setenv("TELEOP_NET_SESSION_ID", "fromenv")
    assert load_settings(NetworkSettings, args).session_id == "fromenv"
    args = _parser().parse_args(
        ["--config", str(cfg), "--session-id", "fromcli", "--connect", "tcp/a:1,tcp/b:2"]
    )
    s = load_settings(NetworkSettings, args)
    assert s.session_id == "fromcli" and s.connect == ["tcp/a:1", "tcp/b:2"] and s.heartbeat_hz == 4.0


def test_bad_values_name_the_field(tmp_path) -> None:
    with pytest.raises(SettingsError, match="session_id"):
        load_settings(NetworkSettings, _parser().parse_args(["--session-id", "Has Spaces"]))
    with pytest.raises(SettingsError, match="heartbeat_hz"):
        load_settings(NetworkSettings, _parser().parse_args(["--heartbeat-hz", "-1"]))
    bad = tmp_path / "bad.toml"
    bad.write_text("[network\n")
    with pytest.raises(SettingsError, match="bad.toml"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(bad)]))
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[network]\nbogus = 1\n")
    with pytest.raises(SettingsError, match="bogus"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(unknown)]))


def test_config_file_problems_name_the_file(tmp_path) -> None:
    typo = tmp_path / "typo.toml"
    typo.write_text("[networc]\nsession_id = 'x'\n")
    with pytest.raises(SettingsError, match=r"typo.toml: unknown table\(s\) \['networc'\]"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(typo)]))
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[network]\nheartbeat_hz = 'fast'\n")
    with pytest.raises(SettingsError, match=r"heartbeat_hz \(config file .*wrong.toml \[network\]\)"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(wrong)]))
    with pytest.raises(SettingsError, match="cannot be read"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(tmp_path)]))  # a directory
    latin = tmp_path / "latin.toml"
    latin.write_bytes("[network]\nsession_id = 'caf\xe9'\n".encode("latin-1"))
    with pytest.raises(SettingsError, match="latin.toml cannot be read"):
        load_settings(NetworkSettings, _parser().parse_args(["--config", str(latin)]))


def test_every_settings_table_is_known() -> None:
    import services.operator_side.settings
    import services.recognizer.perception.settings
    import services.recognizer.settings
    import services.robot_side.settings  # noqa: F401
    from shared.settings import TOML_TABLES, TeleopSettings

    def subclasses(cls: type) -> list[type]:
        return [c for sub in cls.__subclasses__() for c in (sub, *subclasses(sub))]

    tables = [c.toml_table for c in subclasses(TeleopSettings) if c.toml_table and "test" not in c.__module__]
    assert set(tables) <= set(TOML_TABLES) and len(tables) == len(set(tables)), tables


def test_help_documents_every_field_with_default_and_env() -> None:
    text = _parser().format_help()
    for name in NetworkSettings.model_fields:
        assert "--" + name.replace("_", "-") in text
        assert "TELEOP_NET_" + name.upper() in text
    assert "default: tcp/127.0.0.1:7447" in text


def test_list_fields_from_env_accept_commas_and_json(monkeypatch) -> None:
    monkeypatch.setenv("TELEOP_NET_CONNECT", "tcp/127.0.0.1:1, tcp/127.0.0.1:2")
    assert NetworkSettings().connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    monkeypatch.setenv("TELEOP_NET_CONNECT", '["tcp/127.0.0.1:3"]')
    assert NetworkSettings().connect == ["tcp/127.0.0.1:3"]
    monkeypatch.setenv("TELEOP_NET_CONNECT", "tcp/127.0.0.1:4")
    assert NetworkSettings().connect == ["tcp/127.0.0.1:4"]


@pytest.mark.parametrize(
    "flag, value",
    [
        ("--connect-retry-s", "inf"),
        ("--connect-retry-s", "nan"),
        ("--connect-retry-s", "1e12"),  # overflowed the retry loop's wait
        ("--connect-retry-s", "1e-9"),  # a retry storm
        ("--heartbeat-hz", "inf"),  # a heartbeat loop that never sleeps
        ("--heartbeat-hz", "nan"),
        ("--heartbeat-hz", "1000"),
    ],
)
def test_retry_pause_and_heartbeat_rate_are_finite_and_bounded(flag: str, value: str) -> None:
    with pytest.raises(SettingsError, match=flag[2:].replace("-", "_")):
        load_settings(NetworkSettings, _parser().parse_args([flag, value]))


@pytest.mark.parametrize(
    "value", ["foo", "tcp/127.0.0.1", "127.0.0.1:7447", "tcp/:7447", "tcp/127.0.0.1:99999", "tcp/a b:1"]
)
@pytest.mark.parametrize("flag", ["--connect", "--listen"])
def test_malformed_endpoints_are_refused_naming_the_field(flag: str, value: str) -> None:
    with pytest.raises(SettingsError, match=rf"{flag[2:]}.*<proto>/<host>:<port>"):
        load_settings(NetworkSettings, _parser().parse_args([flag, value]))


def test_well_formed_endpoints_are_accepted() -> None:
    from shared.settings import RouterSettings

    eps = ["tcp/127.0.0.1:7447", "tcp/zenoh-router:7447", "udp/[::1]:7447", "tcp/0.0.0.0:0?iface=lo"]
    assert NetworkSettings(connect=eps, listen=eps).connect == eps
    assert RouterSettings(listen=eps).listen == eps
    with pytest.raises(ValueError, match="listen"):
        RouterSettings(listen=["tcp/127.0.0.1"])


def test_errors_name_the_layer_that_set_the_value(tmp_path, monkeypatch) -> None:
    """By source, not by comparing values: an env value was never named, and a file's list item,
    NaN or string split into a list lost its "(config file ...)"."""
    monkeypatch.setenv("TELEOP_NET_HEARTBEAT_HZ", "abc")
    with pytest.raises(SettingsError, match=r"heartbeat_hz \(env TELEOP_NET_HEARTBEAT_HZ\): .*\(got 'abc'\)"):
        load_settings(NetworkSettings, _parser().parse_args([]))
    with pytest.raises(SettingsError, match=r"heartbeat_hz \(flag --heartbeat-hz\): "):
        load_settings(NetworkSettings, _parser().parse_args(["--heartbeat-hz", "-1"]))  # the flag wins
    monkeypatch.delenv("TELEOP_NET_HEARTBEAT_HZ")
    for body, field in (
        ("connect = [1]", r"connect\.0"),
        ("heartbeat_hz = nan", "heartbeat_hz"),
        ("connect = 'tcp/localhost'", "connect"),  # a string, split into a list before validation
    ):
        cfg = tmp_path / "net.toml"
        cfg.write_text(f"[network]\n{body}\n")
        with pytest.raises(SettingsError, match=rf"{field} \(config file .*net.toml \[network\]\): "):
            load_settings(NetworkSettings, _parser().parse_args(["--config", str(cfg)]))
    with pytest.raises(SettingsError, match=r"invalid NetworkSettings: heartbeat_hz: "):
        load_settings(NetworkSettings, heartbeat_hz=-1)  # from code: no layer to name


def test_a_misspelt_env_variable_is_warned_about_not_ignored(monkeypatch, caplog) -> None:
    """TELEOP_NET_HEARTBEAT=5 was silently ignored while the same typo in the file is refused."""
    import logging

    monkeypatch.setenv("TELEOP_NET_HEARTBEAT", "5")
    monkeypatch.setenv("TELEOP_NET_CONNECT", "tcp/127.0.0.1:1")  # a field
    monkeypatch.setenv("TELEOP_ROBOT_WATCHDOG", "5")  # another model's prefix: its business
    monkeypatch.setenv("TELEOP_DIE_WITH_PARENT", "1")  # internal (services/cli.py)
    with caplog.at_level(logging.WARNING, logger="shared.settings"):
        s = load_settings(NetworkSettings, _parser().parse_args([]))
    assert s.heartbeat_hz == 2.0  # warned, not refused
    warned = [r.getMessage() for r in caplog.records if r.name == "shared.settings"]
    assert len(warned) == 1, warned
    assert "TELEOP_NET_HEARTBEAT " in warned[0] and "did you mean TELEOP_NET_HEARTBEAT_HZ?" in warned[0]


def test_a_variable_of_a_model_with_a_longer_prefix_is_not_a_typo(monkeypatch, caplog) -> None:
    import logging
    from typing import ClassVar

    from pydantic_settings import SettingsConfigDict

    from shared.settings import TeleopSettings

    class _Nested(TeleopSettings):  # e.g. a future TELEOP_NET_IMPAIR_ model beside NetworkSettings
        model_config = SettingsConfigDict(env_prefix="TELEOP_NET_TESTNESTED_")
        toml_table: ClassVar[str] = ""
        rate: float = 1.0

    monkeypatch.setenv("TELEOP_NET_TESTNESTED_RATE", "2")
    with caplog.at_level(logging.WARNING, logger="shared.settings"):
        load_settings(NetworkSettings, _parser().parse_args([]))
        assert load_settings(_Nested).rate == 2.0
    assert not [r for r in caplog.records if r.name == "shared.settings"]


@pytest.mark.parametrize(
    "argv, env", [(["--connect", ""], {}), (["--connect", " , "], {}), ([], {"TELEOP_NET_CONNECT": ""})]
)
def test_a_client_with_no_endpoint_is_refused(argv, env, monkeypatch) -> None:
    """`--connect ''` retried for ever against "-"."""
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(
        SettingsError, match=r"connect \((flag --connect|env TELEOP_NET_CONNECT)\): .*at least one endpoint"
    ):
        load_settings(NetworkSettings, _parser().parse_args(argv))
    assert load_settings(NetworkSettings, _parser().parse_args([*argv, "--mode", "peer"])).connect == []


def test_a_router_with_no_listen_endpoint_is_refused() -> None:
    """`teleop router --listen ''` printed "router ready on " and listened on nothing."""
    from shared.settings import RouterSettings

    p = argparse.ArgumentParser()
    add_settings_arguments(p, RouterSettings, "router")
    with pytest.raises(
        SettingsError, match=r"listen \(flag --listen\): .*at least one endpoint to listen on"
    ):
        load_settings(RouterSettings, p.parse_args(["--listen", ""]))
