"""The Training section and the rollout videos, from a store with known results."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cotrainctl.analysis.results import SweepResults
from cotrainctl.evaluate.video import CRITERIA_STRIP_PX, OUTSIDE_COLOR, WITHIN_COLOR
from cotrainctl.report import build_report
from cotrainctl.report import videos as videos_module
from cotrainctl.report.sections import build_sections
from cotrainctl.store.db import Store
from cotrainctl.store.results import load_sweep_results
from tests.report.fabricate import FILMED, LOG_EVERY, fabricate, gif_frame_count, train_loss

ENV = {"python": "test"}


def _load(store: Store) -> SweepResults:
    with store.session(readonly=True) as session:
        return load_sweep_results(session, "fab")


def _section(results: SweepResults, section_id: str):  # type: ignore[no-untyped-def]
    return next(s for s in build_sections(results, n_bootstrap=50, environment=ENV)
                if s.id == section_id)


def test_train_loss_checkpoints_and_params_reach_the_results(store: Store) -> None:
    made = fabricate(store)
    results = _load(store)
    by = {p.policy_id: p for p in results.policies}
    policy = by[made.trains[(400, "0.5")]]
    assert policy.train_loss_curve == {s: train_loss("0.5", s) for s in range(50, 201, 50)}
    assert policy.test_loss_curve == {100: 0.5, 200: 0.25}
    assert policy.per_checkpoint == {"100": {"n": 4, "successes": 1},
                                     "200": {"n": 4, "successes": 2}}
    assert policy.train_params["preset"] == "tiny" and policy.train_params["steps"] == 200
    assert policy.eval_params["trials"] == 4 and policy.eval_params["video_trials"] == 2
    # the JSON round trip keeps the new fields
    again = SweepResults.from_dict(json.loads(json.dumps(results.to_dict())))
    assert again.policy(policy.policy_id).train_loss_curve == policy.train_loss_curve  # type: ignore[union-attr]
    filmed = by[made.trains[FILMED]]
    assert [(v.trial, v.success) for v in filmed.videos] == [(0, True), (1, False)]
    assert again.policy(filmed.policy_id).videos == filmed.videos  # type: ignore[union-attr]


def test_training_section_tabulates_and_draws_every_policy(store: Store, tmp_path: Path) -> None:
    made = fabricate(store)
    section = _section(_load(store), "training")
    assert not section.missing
    summary = next(t for t in section.tables if t.name == "training_summary")
    assert len(summary.rows) == 6  # one per trained policy
    columns = summary.columns
    row = next(r for r in summary.rows if r[columns.index("|D_S|")] == 400
               and r[columns.index("α")] == "0.5")
    assert row[columns.index("last step")] == 200
    assert row[columns.index("last train loss")] == pytest.approx(train_loss("0.5", 200))
    assert row[columns.index("chosen checkpoint")] == 200
    assert row[columns.index("test loss (chosen)")] == 0.25
    # one figure for the vanilla configuration: one panel per cell (|D_S| = 100 and 400)
    assert [f.name for f in section.figures] == ["training_vanilla"]
    panels = [a for a in section.figures[0].figure.axes if a.get_visible()]
    assert sorted(a.get_title() for a in panels) == ["|D_T|=10 |D_S|=100", "|D_T|=10 |D_S|=400"]
    # each panel: per α a train line and a test line and the chosen-checkpoint star
    assert all(len(a.get_lines()) == 3 * 3 for a in panels)
    files = build_report(_load(store), tmp_path / "report", "md,csv", n_bootstrap=50,
                         environment=ENV)
    with (tmp_path / "report" / "csv" / "training_curves.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    n_train = 200 // LOG_EVERY
    assert len(rows) == 6 * (n_train + 2)
    point = next(r for r in rows if r["policy_id"] == made.trains[(100, "natural")]
                 and r["metric"] == "train_loss" and r["step"] == "150")
    assert float(point["value"]) == pytest.approx(train_loss("natural", 150))
    chosen = [r for r in rows if r["is_chosen_checkpoint"] == "True"]
    assert {(r["metric"], r["step"]) for r in chosen} == {("train_loss", "200"),
                                                         ("test_loss", "200")}
    assert (tmp_path / "report" / "figures" / "training_vanilla.png").exists()
    markdown = files.markdown.read_text()  # type: ignore[union-attr]
    assert "## Training" in markdown and "figures/training_vanilla.png" in markdown


def test_a_sweep_without_metrics_says_what_the_training_section_lacks(store: Store,
                                                                      tmp_path: Path) -> None:
    fabricate(store, metrics=False, videos=False)
    section = _section(_load(store), "training")
    assert section.absent and not section.figures
    assert section.missing == ["none of the 6 evaluated policies has training metrics "
                               "(train_loss, test_loss) in the store"]
    files = build_report(_load(store), tmp_path / "r", "md", n_bootstrap=50, environment=ENV)
    markdown = files.markdown.read_text()  # type: ignore[union-attr]
    assert "**Training**: none of the 6 evaluated policies has training metrics" in markdown
    assert "**Rollout videos**: no evaluation recorded videos" not in markdown  # they were asked
    assert "**Rollout videos**: 6 evaluations recorded videos but none" in markdown


def _strip_colours(frame: np.ndarray) -> tuple[int, int]:
    """Pixels close to the 'met' green and the 'not met' red in a frame's criteria strip."""
    strip = frame[-CRITERIA_STRIP_PX:].astype(int)
    near = [int((np.abs(strip - np.array(c)).max(axis=-1) < 40).sum())
            for c in (WITHIN_COLOR, OUTSIDE_COLOR)]
    return near[0], near[1]


@pytest.mark.parametrize("mp4", [False, True])
def test_best_and_worst_rollouts_are_written_beside_the_report(store: Store, tmp_path: Path,
                                                               monkeypatch, mp4: bool) -> None:  # type: ignore[no-untyped-def]
    if mp4:
        pytest.importorskip("imageio_ffmpeg")
    else:
        monkeypatch.setattr(videos_module, "mp4_available", lambda: False)
    made = fabricate(store)
    out = tmp_path / "report"
    files = build_report(_load(store), out, "md,html", n_bootstrap=50, environment=ENV)
    suffix = ".mp4" if mp4 else ".gif"
    names = sorted(p.name for p in files.videos)
    assert len(names) == 2 and all(n.endswith(suffix) for n in names)
    best = next(p for p in files.videos if p.stem.endswith("_best"))
    worst = next(p for p in files.videos if p.stem.endswith("_worst"))
    assert best.parent == out / "videos" and best.stat().st_size > 0
    html = files.html.read_text()  # type: ignore[union-attr]
    markdown = files.markdown.read_text()  # type: ignore[union-attr]
    for path in (best, worst):
        assert f'src="videos/{path.name}"' in html
        assert f"](videos/{path.name})" in markdown
    assert ("<video " in html) == mp4
    assert "best: trial 0, success" in html and "worst: trial 1, failure (timeout)" in html
    if mp4:
        import imageio_ffmpeg

        reader = imageio_ffmpeg.read_frames(str(best))
        meta = reader.__next__()
        frames = list(reader)
        assert len(frames) == made.frames[0]
        assert meta["size"] == (480, 160 + CRITERIA_STRIP_PX)
        return
    # GIFs: every recorded frame, the criteria strip under each, green when met, red when not
    assert gif_frame_count(best) == made.frames[0] and gif_frame_count(worst) == made.frames[1]
    frames, _ = videos_module.read_gif_frames(best)
    assert frames[0].shape == (160 + CRITERIA_STRIP_PX, 480, 3)
    first_green, first_red = _strip_colours(frames[0])
    last_green, last_red = _strip_colours(frames[-1])
    assert first_red > 0 and last_green > first_green and last_red == 0
    worst_frames, _ = videos_module.read_gif_frames(worst)
    assert _strip_colours(worst_frames[-1])[1] > 0


def test_a_sweep_without_recorded_videos_says_so(store: Store) -> None:
    fabricate(store, videos=False)
    section = _section(_load(store), "rollout-videos")
    assert section.absent and section.missing == [
        "6 evaluations recorded videos but none of the chosen checkpoints' video files were "
        "found in the store's artifacts"]


def test_the_eval_task_records_the_criteria_of_every_video_frame(tmp_path: Path) -> None:
    from cotrainctl.tasks.registry import register
    from tests.tasks.test_eval_task import PARAMS, ToyEvalTask, events, run

    register(ToyEvalTask)
    artifact = run(tmp_path, {**PARAMS, "trials": 2, "checkpoints": "latest", "prune": "none",
                              "video_trials": 1, "time_limit_s": 3.0})
    trials = {t["data"]["trial"]: t["data"] for t in events(tmp_path, "trials")}
    assert "track" not in trials[1]  # only video trials carry one
    track = trials[0]["track"]
    frames = gif_frame_count(artifact / "videos" / "300" / "trial_0000.gif")
    assert {len(v) for v in track.values()} == {frames}
    assert track["position_error_m"][-1] == pytest.approx(trials[0]["position_error_m"], abs=1e-4)
    assert track["angle_error_rad"][-1] == pytest.approx(trials[0]["angle_error_rad"], abs=1e-4)
    # the pusher starts at home
    assert track["home_error_m"][0] == pytest.approx(0.0, abs=0.02)
    # the published outputs are those of the kind's version: no track in trials.jsonl
    logged = [json.loads(line) for line in (artifact / "trials.jsonl").read_text().splitlines()]
    assert all("track" not in row for row in logged)
    assert not math.isnan(track["home_error_m"][-1])


def test_a_real_drake_evaluation_reaches_the_report_with_its_criteria_track(
        store: Store, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The shipped eval kind in the Drake target env → its events in the store → the report."""
    import shutil
    import sys

    from cotrainctl.store.events import ingest_events
    from cotrainctl.tasks.execute import input_ref, run_inline

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate"))
    from eval_checkpoints import write_tiny_train_output

    monkeypatch.setattr(videos_module, "mp4_available", lambda: False)
    made = fabricate(store, videos=False)
    eval_id = made.evals[FILMED]
    train = write_tiny_train_output(tmp_path / "train", steps=(20,), image_size=40)
    params = {"env": "target", "trials": 2, "time_limit_s": 1.0, "image_size": 40,
              "prune": "none", "seed": 3, "video_trials": 2}
    artifact = run_inline("eval", params, tmp_path / "run", task_id="ev",
                          inputs={"policy": input_ref("train", "tr", train)})
    target = store.layout.artifact_dir("eval", eval_id)
    shutil.copytree(artifact, target)
    with store.session() as session:
        from sqlalchemy import delete

        from cotrainctl.store.models import TaskModel, TrialModel

        session.execute(delete(TrialModel).where(TrialModel.task_id == eval_id))
        session.query(TaskModel).filter(TaskModel.id == eval_id).update(
            {"summary": {"best_checkpoint": 20}}, synchronize_session=False)
        assert ingest_events(session, eval_id, tmp_path / "run" / "work" / "ev") > 0
    policy = _load(store).policy(made.trains[FILMED])
    assert policy is not None and [v.trial for v in policy.videos] == [0, 1]
    for video in policy.videos:
        frames = gif_frame_count(Path(video.path))
        assert {len(v) for v in video.track.values()} == {frames}
        # the first frame is one control step after the start, at home
        assert video.track["home_error_m"][0] < 0.05
        assert video.track["position_error_m"][-1] == pytest.approx(video.position_error_m,
                                                                    abs=1e-4)
    files = build_report(_load(store), tmp_path / "report", "html", n_bootstrap=50,
                         environment=ENV)
    assert len(files.videos) == 2  # two failures: the closest and the furthest from the goal
    page = files.html.read_text()  # type: ignore[union-attr]
    assert all(f'src="videos/{p.name}"' in page for p in files.videos)
    written, _ = videos_module.read_gif_frames(files.videos[0])
    assert len(written) == gif_frame_count(Path(policy.videos[0].path))


def test_videos_of_a_url_store_are_found_in_its_recorded_folder(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'db' / 'study.db'}"
    (tmp_path / "db").mkdir()
    store = Store.open(url, artifacts=tmp_path / "files")
    try:
        made = fabricate(store)
        assert store.layout.root == (tmp_path / "files").resolve()
        with store.session(readonly=True) as session:
            policy = load_sweep_results(session, "fab").policy(made.trains[FILMED])
        assert policy is not None and len(policy.videos) == 2
        assert all(Path(v.path).is_relative_to(tmp_path / "files") for v in policy.videos)
    finally:
        store.dispose()


def test_an_unreadable_recording_becomes_a_missing_note(store: Store, tmp_path: Path,
                                                        monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(videos_module, "mp4_available", lambda: False)
    made = fabricate(store)
    broken = store.layout.artifact_dir("eval", made.evals[FILMED]) / "videos/200/trial_0001.gif"
    broken.write_bytes(b"not a gif")
    files = build_report(_load(store), tmp_path / "r", "html", n_bootstrap=50, environment=ENV)
    assert [p.stem.rsplit("_", 1)[-1] for p in files.videos] == ["best"]
    assert sorted(p.name for p in (tmp_path / "r" / "videos").iterdir()) == [files.videos[0].name]
    notes = files.missing["rollout-videos"]
    assert len(notes) == 1 and notes[0].endswith(f"cannot read or encode {broken}")
    assert "cannot read or encode" in files.html.read_text()  # type: ignore[union-attr]
