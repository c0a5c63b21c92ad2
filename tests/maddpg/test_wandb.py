"""W&B logging against the real ``wandb`` package, offline: tiny runs of the examples with
``--logger wandb`` write offline runs whose record files hold the scalars, the recipe and the
GIF and plots as media. Nothing here needs a network: every run is offline and W&B's folders
are under the test's temporary directory.

The runs are read back from their ``.wandb`` record file (W&B's append-only log of protobuf
records, the file ``wandb sync`` uploads), with the record classes of ``wandb.proto``.
"""

from __future__ import annotations

import hashlib
import json
import math
import socket
import time
from pathlib import Path

import pytest

from tests.scripts import ROOT, load_script

pytest.importorskip("wandb")  # in the dev extra; without it this module has nothing to test

_BLOCK = 32 * 1024  # the record file is a LevelDB-style log of 32 KiB blocks
_HEADER = 7  # ":W&B", a 2-byte magic, a version byte; each chunk: crc32c, length, type


def read_run_records(path: Path) -> list:
    """Every ``wandb_internal_pb2.Record`` of one ``run-*.wandb`` file, in order.

    Chunks are ``crc32c (4) | length (2, little endian) | type (1) | data``: type 1 is a whole
    record, 2/3/4 the first/middle/last part of one split over blocks; a block's tail shorter
    than a header is padding.

    Args:
        path: the ``run-<id>.wandb`` file of a run folder.
    """
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a W&B record file"
    pos, pending, raw = _HEADER, b"", []
    while pos + _HEADER <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < _HEADER:
            pos += left
            continue
        length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
        chunk = data[pos + _HEADER:pos + _HEADER + length]
        if len(chunk) < length:  # the writer is still at it: the last chunk is not complete
            break
        pos += _HEADER + length
        if kind == 1:
            raw.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            raw.append(pending + chunk)
    records = []
    for chunk in raw:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(chunk)
        records.append(record)
    return records


def history_rows(records) -> list[dict]:
    """The logged rows (``run.log`` calls): ``{key: value}``, nested media keys joined by ``/``."""
    rows = []
    for r in records:
        if r.WhichOneof("record_type") == "history":
            rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item})
    return rows


def run_config(records) -> dict:
    """The run's config, values decoded: ``wandb.init(config=...)`` (in the run record) and
    the later ``config.update`` calls (config records)."""
    config = {}
    for r in records:
        kind = r.WhichOneof("record_type")
        if kind in ("run", "config"):
            for item in (r.run.config if kind == "run" else r.config).update:
                config[item.key or "/".join(item.nested_key)] = json.loads(item.value_json)
    return config


def offline_runs(folder: Path, timeout: float = 20.0) -> dict[str, tuple[Path, list]]:
    """``{run name: (run folder, records)}`` of the offline runs under ``folder/wandb``; a folder
    without one record file holding a run record is named ``<no run record: folder name>``.

    ``run.finish()`` returns once W&B's service has the run's exit, but the service writes the
    record file's last blocks a moment later: wait (up to ``timeout`` s) until every run's file
    holds its exit record.
    """
    deadline = time.monotonic() + timeout
    while True:
        runs, complete = {}, True
        for run_dir in sorted((folder / "wandb").glob("offline-run-*")):
            record_files = list(run_dir.glob("run-*.wandb"))
            records = read_run_records(record_files[0]) if len(record_files) == 1 else []
            kinds = [r.WhichOneof("record_type") for r in records]
            complete &= "exit" in kinds
            run = next((r.run for r, k in zip(records, kinds) if k == "run"), None)
            runs[run.display_name if run is not None else f"<no run record: {run_dir.name}>"] = (run_dir, records)
        if (complete and runs) or time.monotonic() > deadline:
            return runs
        time.sleep(0.1)


def scalars(rows: list[dict]) -> dict[str, list[tuple[int, float]]]:
    """``{key: [(step, value), ...]}`` of the logged numbers, each at the step torchrl's
    ``WandbLogger`` logs beside it (``<prefix>/step``, or ``step`` for a key without ``/``)."""
    out: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        for key, value in row.items():
            prefix, sep, leaf = key.rpartition("/")
            if key.startswith("_") or leaf == "step" or leaf.startswith("_") or not isinstance(value, (int, float)):
                continue
            step = row.get(f"{prefix}/step" if sep else "step")
            if step is not None:
                out.setdefault(key, []).append((step, value))
    return out


def media_file(run_dir: Path, row: dict, key: str) -> Path:
    """The file a media entry of a history row points to, inside the run's ``files/``."""
    return run_dir / "files" / row[f"{key}/path"]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    """W&B offline, quiet, with every folder it writes (runs, cache, config, data) under ``tmp_path``,
    and no connection from this process to anything but this machine: one is refused, recorded,
    and fails the test. (W&B's Go service is another process; the suite runs with no network.)"""
    for name, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_DIR": str(tmp_path / "wandb_dir"),
                        "WANDB_CACHE_DIR": str(tmp_path / "wandb_cache"),
                        "WANDB_CONFIG_DIR": str(tmp_path / "wandb_config"),
                        "WANDB_DATA_DIR": str(tmp_path / "wandb_data")}.items():
        monkeypatch.setenv(name, value)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    attempts = []
    connect, connect_ex = socket.socket.connect, socket.socket.connect_ex

    def local_only(real):
        def guarded(sock, address):
            if sock.family in (socket.AF_INET, socket.AF_INET6) and address[0] not in ("127.0.0.1", "::1", "localhost"):
                attempts.append(address)
                raise OSError(f"network connection to {address} refused by the test")
            return real(sock, address)
        return guarded

    monkeypatch.setattr(socket.socket, "connect", local_only(connect))
    monkeypatch.setattr(socket.socket, "connect_ex", local_only(connect_ex))
    yield tmp_path
    assert attempts == [], f"tried the network: {attempts}"


def test_maddpg_example_with_logger_wandb_writes_scalars_config_and_the_gif(offline_wandb, capsys):
    """examples/maddpg.py --logger wandb, one 128-frame iteration of the smoke recipe: one offline
    run in the run folder, named after the recipe, whose records hold the training scalars at
    the frame count, the final evaluation of both eval scenarios, the recipe as config, and the
    battle GIF as a video-file media entry whose stored copy is the GIF byte for byte."""
    out = offline_wandb / "run"
    example = load_script("examples/maddpg.py")
    assert example.main(["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--output-dir", str(out),
                         "--frames", "128", "--eval-battles", "2", "--gif-steps", "3", "--no-progress",
                         "--no-baselines", "--logger", "wandb"]) == 0
    capsys.readouterr()
    runs = offline_runs(out)
    assert list(runs) == ["maddpg_smoke-train-1-seed0"]
    run_dir, records = runs["maddpg_smoke-train-1-seed0"]
    rows = history_rows(records)

    logged = scalars(rows)
    # one collector batch of 128 frames, then the smoke recipe's 4 gradient steps
    assert logged["replay/size"] == [(128, 128.0)] and logged["updates"] == [(128, 4.0)]
    for key in ("loss/loss_value", "loss/loss_actor", "time/frames_per_s", "exploration/eps"):
        ((step, value),) = logged[key]
        assert step == 128 and math.isfinite(value), key
    assert logged["time/frames_per_s"][0][1] > 0
    for scenario in ("train-1", "test-1"):  # the final evaluation, at the frames trained
        ((step, success),) = logged[f"final/{scenario}/success_rate"]
        assert step == 128 and 0.0 <= success <= 100.0
        assert f"final/{scenario}/reward_std" in logged

    (battle,) = [r for r in rows if "media/battle/_type" in r]
    assert battle["media/battle/_type"] == "video-file" and battle["media/step"] == 128
    stored = media_file(run_dir, battle, "media/battle")
    assert stored.suffix == ".gif" and sha256(stored) == sha256(out / "battle.gif")

    config = run_config(records)
    assert config["name"] == "maddpg_smoke" and config["train"]["total_frames"] == 128
    assert config["logger"]["backend"] == "wandb" and config["logger"]["wandb_mode"] == "offline"
    assert any(r.WhichOneof("record_type") == "exit" for r in records)  # the run was finished
    assert not (out / "scalars").exists()  # W&B instead of CSV, not beside it


def _png(path: Path, colour: tuple[int, int, int]) -> Path:
    from PIL import Image

    Image.new("RGB", (8, 6), colour).save(path)
    return path


def _gif(path: Path) -> Path:
    from PIL import Image

    frames = [Image.new("RGB", (8, 6), (40 * i, 0, 0)) for i in range(3)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=100)
    return path


def test_mw_maddpg_runs_are_separate_and_the_summary_run_holds_plots_and_gif(offline_wandb):
    """examples/mw_maddpg.py's loggers: each make_logger call is a run of its own (W&B's default
    would hand the second wandb.init the first, still active run, and every method's scalars
    would land in the first run), and log_summary_media puts every plot and the GIF into a
    ``summary`` run as image and video media, the PNGs with their size."""
    example = load_script("examples/mw_maddpg.py")
    out = offline_wandb / "job"
    args = example.parse_args(["--logger", "wandb", "--output-dir", str(out), "--budget", "test"])
    first = example.make_logger(args, out, "mw-maddpg-seed0")
    second = example.make_logger(args, out, "maddpg-seed0")
    first.log_scalar("meta/meta_loss", 1.5, step=1)
    second.log_scalar("collect/frames", 64.0, step=1)
    from uavswarm.maddpg.trainer import close_logger

    close_logger(first)
    close_logger(second)
    out.mkdir(parents=True, exist_ok=True)
    files = [_png(out / "reward_curves.png", (200, 0, 0)), _png(out / "task_weights.png", (0, 0, 200)),
             _gif(out / "battle_test-1.gif"), out / "results.md"]
    files[-1].write_text("# table\n")
    example.log_summary_media(args, out, files)

    runs = offline_runs(out / "logs")
    assert sorted(runs) == ["maddpg-seed0", "mw-maddpg-seed0", "summary"]
    assert [r["meta/meta_loss"] for r in history_rows(runs["mw-maddpg-seed0"][1]) if "meta/meta_loss" in r] == [1.5]
    assert not any("collect/frames" in r for r in history_rows(runs["mw-maddpg-seed0"][1]))
    assert [r["collect/frames"] for r in history_rows(runs["maddpg-seed0"][1]) if "collect/frames" in r] == [64.0]

    run_dir, records = runs["summary"]
    media = {k.rsplit("/", 1)[0]: r for r in history_rows(records) for k in r if k.endswith("/_type")}
    assert sorted(media) == ["media/battle_test-1", "media/reward_curves", "media/task_weights"]  # not results.md
    for key, source in (("media/reward_curves", files[0]), ("media/task_weights", files[1])):
        assert media[key][f"{key}/_type"] == "image-file"
        assert (media[key][f"{key}/width"], media[key][f"{key}/height"]) == (8, 6)
        assert sha256(media_file(run_dir, media[key], key)) == sha256(source)
    assert media["media/battle_test-1"]["media/battle_test-1/_type"] == "video-file"
    assert sha256(media_file(run_dir, media["media/battle_test-1"], "media/battle_test-1")) == sha256(files[2])


def test_log_media_refuses_other_files_and_skips_loggers_without_media(offline_wandb):
    """log_media takes PNG/JPEG/GIF files into a W&B run, refuses other files with the path in
    the message, and returns False for a CSV logger (whose folder gets nothing)."""
    from torchrl.record.loggers import CSVLogger

    from uavswarm.maddpg.trainer import close_logger, log_media, make_wandb_logger

    csv_logger = CSVLogger(exp_name="csv", log_dir=str(offline_wandb / "csv"))
    png = _png(offline_wandb / "plot.png", (0, 90, 0))
    assert log_media(csv_logger, "media/plot", png) is False
    assert not any(p.is_file() for p in (offline_wandb / "csv").rglob("*"))
    logger = make_wandb_logger("media", offline_wandb / "wb")
    assert log_media(logger, "media/plot", png, step=7) is True
    with pytest.raises(ValueError, match=r"results\.md is not a PNG, JPEG or GIF file"):
        log_media(logger, "media/table", offline_wandb / "results.md")
    close_logger(logger)
    ((run_dir, records),) = offline_runs(offline_wandb / "wb").values()
    (row,) = [r for r in history_rows(records) if "media/plot/_type" in r]
    assert row["media/step"] == 7 and sha256(media_file(run_dir, row, "media/plot")) == sha256(png)
