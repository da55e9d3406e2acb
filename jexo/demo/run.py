"""``jexo demo``: the paper's whole study replayed on virtual subjects, as cached stages.

1. cohort: 9 virtual subjects (7 training + 2 validation), both controller conditions,
   level walking, ramps and stairs; 2 external subjects for the online test (paper design).
2. train: FEM and CPM ensembles (the default preset; the paper-size one on a GPU or asked for).
3. evaluate: feature MAE, CPM R^2 and calibration on the validation subjects and on the
   external subjects (never seen in training).
4. closed_loop: the paper's Fig. 2 protocol in MJX for the external subjects.
5. report: ``report.md`` with the figures and one table of paper numbers beside ours.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from jexo.demo.stages import prepare_output, run_stage

EXTERNAL_SEED_OFFSET = 1000  # the external subjects are drawn with seed + this


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo; ``quick()`` shrinks everything but keeps the same pipeline."""

    subjects: int = 9  # paper: 9 participants (7 training + 2 validation)
    external_subjects: int = 2  # paper: 2 new users for the online test
    minutes: float = 4.0  # walking per subject, shared by the two controller conditions
    train_preset: str = "default"  # jexo.train.config: the conv FEM design
    fem_steps_per_epoch: int | None = None  # None: the preset's
    eval_windows: int = 3000
    eval_samples: int = 64
    sim_segment_s: float = 6.0  # simulated seconds per protocol segment
    sim_samples: int = 64  # Monte-Carlo samples per controller step in the closed loop
    findings_subjects: int = 20  # the paper's findings checked per subject (jexo.sim.findings)
    findings_s: float = 18.0  # simulated seconds per setting (5 settling strides + measure)
    seed: int = 0

    @classmethod
    def quick(cls) -> DemoConfig:
        # tiny's own 4 FEM steps an epoch learn no gait phase (17 % error, no better than
        # the training mean on any step feature); 60 learn it (3 %) but, on the cohort of
        # 1.50-1.95 m users, not a validation user's right step length (0.2 % worse than the
        # training mean); 120 beat the mean on every step feature.
        return cls(minutes=1.5, train_preset="tiny", fem_steps_per_epoch=120,
                   eval_windows=800, eval_samples=32,
                   sim_segment_s=3.0, sim_samples=32, findings_subjects=1, findings_s=6.0)


def run_demo(out: str | Path, config: DemoConfig, *, force: bool = False,
             rerun: bool = False, log=print) -> dict:
    """Run (or resume) every stage into ``out``; returns the report's headline numbers."""
    out = Path(out)
    prepare_output(out, force=force)
    again = rerun  # once a stage runs again, every later stage does too

    def stage(name, params, body):
        nonlocal again
        path, summary, ran = run_stage(out, name, params, body, force=again, log=log)
        again = again or ran
        return path, summary

    cohort_params = {"subjects": config.subjects, "external": config.external_subjects,
                     "minutes": config.minutes, "seed": config.seed}
    cohort, _ = stage("cohort", cohort_params, lambda d: _cohort(d, config))
    run_dir, train_summary = stage("train", {"preset": config.train_preset,
                                             "fem_steps_per_epoch": config.fem_steps_per_epoch,
                                             **cohort_params},
                                   lambda d: _train(d, cohort / "train", config))
    _, eval_summary = stage("evaluate", {"windows": config.eval_windows,
                                         "samples": config.eval_samples, **cohort_params},
                            lambda d: _evaluate(d, run_dir, cohort, train_summary, config))
    _, loop_summary = stage("closed_loop", {"segment_s": config.sim_segment_s,
                                            "samples": config.sim_samples,
                                            "findings_subjects": config.findings_subjects,
                                            "findings_s": config.findings_s, **cohort_params},
                            lambda d: _closed_loop(d, run_dir, config))
    from jexo.demo.report import write_report

    report = write_report(out, train_summary, eval_summary, loop_summary)
    log(f"[report] wrote {report}")
    return {"report": str(report), "train": train_summary, "evaluate": eval_summary,
            "closed_loop": loop_summary}


def _cohort(stage_dir: Path, config: DemoConfig) -> dict:
    from jexo.data.synthetic.generate import generate_cohort

    train = generate_cohort(stage_dir / "train", config.subjects, seed=config.seed,
                            minutes=config.minutes, progress=_dots("cohort"))
    external = generate_cohort(stage_dir / "external", config.external_subjects,
                               seed=config.seed + EXTERNAL_SEED_OFFSET, minutes=config.minutes / 2,
                               progress=_dots("external"))
    print()
    return {"train_trials": len(train), "external_trials": len(external)}


def _train(stage_dir: Path, data: Path, config: DemoConfig) -> dict:
    from jexo.data.dataset import load_dataset
    from jexo.models.artefact import save_artefact
    from jexo.train.config import preset
    from jexo.train.fit import train_controller

    dataset = load_dataset(data)
    train_config = preset(config.train_preset)
    if config.fem_steps_per_epoch is not None:
        train_config = dataclasses.replace(train_config, fem_optim=dataclasses.replace(
            train_config.fem_optim, max_steps_per_epoch=config.fem_steps_per_epoch))
    params, meta, report = train_controller(dataset, train_config,
                                            log_path=stage_dir / "train_log.jsonl")
    meta.provenance["data"] = f"jexo demo synthetic cohort (seed {config.seed})"
    save_artefact(stage_dir, params, meta)
    (stage_dir / "train_report.json").write_text(json.dumps(report, indent=1) + "\n")
    return {"seconds": report["seconds"], "windows": len(dataset),
            "validation_subjects": report["validation_subjects"],
            "fem_epochs": report["fem"]["epochs"], "cpm_epochs": report["cpm"]["epochs"]}


def _evaluate(stage_dir: Path, run_dir: Path, cohort: Path, train: dict,
              config: DemoConfig) -> dict:
    from jexo.data.dataset import load_dataset
    from jexo.evaluate import evaluate, segment_lengths_from_logs

    results = {}
    validation = load_dataset(cohort / "train")
    validation = validation.select(validation.subject_rows(train["validation_subjects"]))
    for name, data in (("validation", validation),
                       ("external", load_dataset(cohort / "external"))):
        # The command response on the subjects never seen in training.
        sweep = name == "external"
        result = evaluate(run_dir, data, n_samples=config.eval_samples,
                          max_windows=config.eval_windows, seed=config.seed,
                          plots=stage_dir / name, command_response=sweep,
                          segment_lengths=segment_lengths_from_logs(cohort / name)
                          if sweep else None, command_windows=config.eval_windows // 5)
        (stage_dir / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
        results[name] = {k: result[k] for k in ("fem_mae", "phase_error_pct", "cpm_r2",
                                                "calibration", "plots", "command_response")
                         if k in result}
    results["latency_ms"] = _step_latency_ms(run_dir, validation.windows[0])
    return results


def _step_latency_ms(run_dir: Path, window, repeats: int = 50) -> float:
    """Median wall time of one full controller step (jitted, warm) on this machine."""
    import time

    import jax
    import numpy as np

    from jexo.propagate.controller import load

    controller = load(run_dir)
    jax.block_until_ready(controller.step(window))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(controller.step(window))
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def _closed_loop(stage_dir: Path, run_dir: Path, config: DemoConfig) -> dict:
    """The paper's Fig. 2 protocol, then stairs up and down, for each external subject."""
    import functools

    import jax
    import numpy as np

    from jexo.data.synthetic.subjects import sample_subjects
    from jexo.models.artefact import load_artefact
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import step
    from jexo.sim import plots
    from jexo.sim.scenario import paper_protocol, run_scenario
    from jexo.sim.x2_model import put_model

    params, meta = load_artefact(run_dir)
    controller = functools.partial(step, config=step_config(meta, n_samples=config.sim_samples))
    model = put_model("jax")
    stages = paper_protocol(config.sim_segment_s)
    segments, figures = [], []
    for i, subject in enumerate(sample_subjects(config.external_subjects,
                                                config.seed + EXTERNAL_SEED_OFFSET)):
        print(f"[closed_loop] subject {subject.id}: {len(stages)} protocol stages + stairs")
        result = run_scenario(model, params, controller, stages, subject=subject,
                              seed=config.seed + i)
        for seg in (*result["stages"], *result["stairs"]):
            segments.append({"subject": subject.id, "closed": seg["name"] != "transparent",
                             **{k: v for k, v in seg.items()
                                if isinstance(v, (int, float, str, bool))}})
        if i == 0:
            trace = result["trace"]
            marks = [(s["name"], s["start_s"], s["end_s"]) for s in result["stages"]]
            figures.append(plots.plot_scenario(trace, marks, stage_dir / "fig2_scenario.png"))
            batched = jax.tree.map(lambda x: np.asarray(x)[None], trace)
            figures.append(plots.plot_power_cycle(batched, stage_dir / "fig5_power_cycle.png"))
            figures.append(plots.plot_kinematics_by_setting(
                result["stairs_traces"], ["stairs up", "stairs down"],
                stage_dir / "fig4_stairs_kinematics.png", title="closed loop on stairs"))
    closed = [s for s in segments if s["closed"]]
    power = {kind: {"mean": float(np.mean([s[f"power_{kind}"] for s in closed])),
                    "std": float(np.std([s[f"power_{kind}"] for s in closed]))}
             for kind in ("hip", "knee")}
    # The paper's findings per subject, guided wearers (jexo.sim.findings): their power
    # (mean +- sd over subjects) is the headline, as the paper's users let the exo lead.
    from jexo.sim.findings import Protocol, markdown, run_protocol
    from jexo.sim.sweep import write_table

    print(f"[closed_loop] findings: {config.findings_subjects} subjects x 2 speeds x 6 settings")
    protocol = Protocol(subjects=config.findings_subjects, duration_s=config.findings_s,
                        seed=config.seed + EXTERNAL_SEED_OFFSET)
    rows_f, findings = run_protocol(model, params, controller, protocol)
    write_table(rows_f, stage_dir / "findings")
    (stage_dir / "findings.json").write_text(json.dumps(findings, indent=1) + "\n")
    figures.append(plots.plot_commanded_vs_realized(rows_f, stage_dir / "commanded_vs_realized.png",
                                                    title="guided wearers, paper protocol"))
    figures.append(plots.plot_findings(rows_f, findings, stage_dir / "findings_per_subject.png"))
    power = {kind: {"mean": findings["power_w"][kind]["mean"],
                    "std": findings["power_w"][kind]["std"]} for kind in ("hip", "knee")}
    rows = [{"name": f"{s['subject']}: {s['name']}", "power_hip_w": s["power_hip"],
             "power_knee_w": s["power_knee"], "rom_hip_deg": float(np.degrees(s["rom_hip"])),
             "rom_knee_deg": float(np.degrees(s["rom_knee"])),
             "falls": int(bool(s.get("fell", False)))} for s in segments]
    (stage_dir / "segments.json").write_text(json.dumps(segments, indent=1) + "\n")
    return {"power_w": power, "segments": rows, "plots": [str(f) for f in figures],
            "findings_md": markdown(findings),
            "findings": [{k: f[k] for k in ("claim", "holds", "n", "delta_median", "unit")}
                         for f in findings["findings"]]}


def _dots(label: str):
    def progress(paths):
        print(f"\r[{label}] wrote {len(paths)} trials of one subject/condition", end="",
              flush=True)

    return progress
