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
