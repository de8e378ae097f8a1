"""``safernav-sim study``: the paper's comparison reproduced in the simulator by one resumable command.

Stages, in order (each writes ``<work>/<stage>/done.json`` when it has finished, so a rerun starts at
the first unfinished one; a training stage interrupted midway resumes from its last checkpoint with
``lerobot-train --resume``):

1. ``data_free`` / ``data_boxes``: expert episodes in randomized corridors (``datagen``), obstacle-free
   (with the scale's recovery episodes) for the backbone's pre-training, with training-appearance
   boxes for SAFER-Nav's fine-tune; frames every 0.2 m (``frame_stride`` 4: 1 Hz at 0.2 m/s), close
   to HuRoN's 0.255 m per step.
2. ``backbone``: ``lerobot-train --policy.type=<the scale's backbone>`` from scratch on ``data_free``:
   ``vint`` (the paper's) or ``gnm`` (the full scale's: the early fusion that learns to drive when
   trained from scratch on a CPU, ``results/training/README.md``). ``--backbone-checkpoint`` gives one
   trained elsewhere instead (as the paper starts from the released ViNT); then ``data_free`` is made
   only for NoMaD.
3. ``gates``: the backbone policy in the obstacle-free TE and CY on every robot of the scale, with
   privileged localization (gate G1) and with its own topomap localization (G2), each robot judged on
   its own, and G1 at the intermediate checkpoints (goal rate vs the training pairs seen, all robots
   pooled).
   ``nomad``: ``lerobot-train --policy.type=nomad`` from scratch on ``data_free`` as the backbone is
   trained (the scale's ``nomad_steps``; none at 0), then G1's trials on it.
4. ``safernav``: ``lerobot-train --policy.type=safernav`` on that backbone, frozen (paper §4.5), on
   ``data_boxes``, once per training seed of ``StudyScale.safernav_seeds`` (``<work>/safernav/seed<N>``,
   each seed marked done on its own, so an interrupted stage trains only the seeds not done).
5. ``segmenter``, ``depth``: the camera-only setting's two networks, ``safernav-distill-segmenter``
   (the floor segmenter SAFER-Nav's ``safernav-segmenter`` row reads its masks from) and
   ``safernav-distill-depth`` (the monocular depth the ``+care-camera`` rows give CARE), each on
   ``data_boxes`` with one budget (``StudyScale.distill_steps`` and ``distill_batch_size``) into
   ``<work>/<stage>/model``; none where ``distill_steps`` is 0. They come after the fine-tunes, which
   the privileged-perception rows need, and before the benchmark, which runs both settings. An
   interrupted distillation starts again from its first step (it keeps no checkpoint).
6. ``benchmark``: ``safernav-sim benchmark`` of SAFER-Nav, the backbone policy and it + CARE (and
   NoMaD and NoMaD + CARE), and their camera-only rows (SAFER-Nav on the distilled segmenter's masks,
   CARE on the distilled depth): TE and CY with out-of-distribution boxes per robot, and the dynamic
   scenarios, with the scale's localization (the full scale's: each method's own topomap localization,
   the paper's protocol) into ``<out>/benchmark``, SAFER-Nav at its first seed; then SAFER-Nav's two
   rows alone at each further seed on the same trials (``<out>/benchmark/seed<N>``); with
   ``privileged_benchmark`` all of it again with privileged localization into
   ``<out>/benchmark_privileged``, the second table.
7. ``random``: randomized held-out corridors with OOD boxes (one row per method; SAFER-Nav per seed).
8. ``safernav_direct``, ``safernav_seg``, ``ablation``: the two ablations (§5.4:
   ``use_seg_only_branch=false``, ``use_direct_path=false``) trained like ``safernav`` (at
   ``StudyScale.seeds_of_ablations``: the first SAFER-Nav seed unless ``ablation_seeds`` says more) and
   compared with it at the same seed on the RoboMaster in TE and CY. The comparison comes first so that a CPU budget that
   runs out leaves the paper's main result, not the ablations.
9. ``report``: ``<out>/tables.md``, ``results.json``, the scatter and trajectory plots, the training
   curves from LeRobot's logs, the gates, the command, the commit and where the time went.

``--scale demo`` runs everything at toy size (a pipeline check, its numbers are not results);
``--scale full`` is the study. Large files (datasets, checkpoints) go to ``--work``; the small
results to ``--out``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

from lerobot_safernav import schema
from lerobot_safernav.sim.evaluation.study_report import write_report
from lerobot_safernav.sim.evaluation.study_scales import SCALES, StudyScale

STAGES = (
    "data_free",
    "data_boxes",
    "backbone",
    "gates",
    "nomad",
    "safernav",
    "segmenter",
    "depth",
    "benchmark",
    "random",
    "safernav_direct",
    "safernav_seg",
    "ablation",
    "report",
)
# The camera-only setting's networks: stage -> the module of its command line (safernav-distill-segmenter,
# safernav-distill-depth), run as ``python -m`` with the study's interpreter
DISTILLATIONS = {
    "segmenter": "lerobot_safernav.segmentation.distill_command",
    "depth": "lerobot_safernav.segmentation.depth_command",
}
ABLATIONS = {
    "safernav": {},
    "safernav_direct": {"use_seg_only_branch": False},  # direct path only
    "safernav_seg": {"use_direct_path": False},  # seg-only branch only
}


@dataclass
class Study:
    scale: StudyScale
    out: Path
    work: Path
    threads: int = 2
    seed: int = 0
    backbone_checkpoint: Path | None = None  # a trained backbone policy given instead of stage "backbone"
    log: list[str] = field(default_factory=list)

    # ----- bookkeeping -----
    def stage_dir(self, stage: str) -> Path:
        return self.work / stage

    def marker(self, stage: str) -> Path:
        return self.stage_dir(stage) / "done.json"

    def is_done(self, stage: str) -> bool:
        return self.marker(stage).is_file()

    def part(self, stage: str, key: str, run) -> dict:
        """``run()`` as one resumable part of ``stage`` (a training seed, one benchmark run): its marker is
        ``<work>/<stage>/<key>/done.json``, a part marked there is not run again (its recorded info is
        returned)."""
        marker = self.stage_dir(stage) / key / "done.json"
        if marker.is_file():
            self.say(f"{stage}: {key} done earlier, skipped ({marker})")
            return json.loads(marker.read_text())
        started = time.perf_counter()
        info = run() or {}
        marker.parent.mkdir(parents=True, exist_ok=True)
        record = {"part": key, "seconds": round(time.perf_counter() - started, 1), **info}
        marker.write_text(json.dumps(record, indent=1))
        return record

    def forget(self, stage: str) -> None:
        """Drop ``stage``'s marker and its parts' (``--redo``)."""
        self.marker(stage).unlink(missing_ok=True)
        for marker in self.stage_dir(stage).glob("*/done.json"):
            marker.unlink()

    def mark_done(self, stage: str, seconds: float, **info) -> None:
        self.marker(stage).parent.mkdir(parents=True, exist_ok=True)
        self.marker(stage).write_text(
            json.dumps({"stage": stage, "seconds": round(seconds, 1), **info}, indent=1)
        )

    def say(self, message: str) -> None:
        line = f"[study {time.strftime('%H:%M:%S')}] {message}"
        print(line, flush=True)

    def environment(self) -> dict:
        env = {
            **os.environ,
            "HF_HUB_OFFLINE": "1",
            "OMP_NUM_THREADS": str(self.threads),
            "WANDB_MODE": "disabled",
        }
        env.setdefault("PYTHONWARNINGS", "ignore")
        return env

    # ----- stages -----
    def run(self, stages: list[str] | None = None) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.work.mkdir(parents=True, exist_ok=True)
        for stage in stages or STAGES:
            if self.is_done(stage):
                self.say(f"{stage}: done earlier, skipped ({self.marker(stage)})")
                continue
            self.say(f"{stage}: starting")
            started = time.perf_counter()
            info = getattr(self, f"stage_{stage}")() or {}
            self.mark_done(stage, time.perf_counter() - started, **info)
            self.say(f"{stage}: finished in {time.perf_counter() - started:.0f} s")

    def dataset(self, stage: str) -> Path:
        return self.stage_dir(stage) / "dataset"

    def _generate(
        self,
        stage: str,
        obstacles: bool,
        runs: int,
        seed: int,
        recovery_runs: int = 0,
        end_recovery_runs: int = 0,
    ) -> dict:
        from lerobot_safernav.sim.datagen import generate_dataset

        root = self.dataset(stage)
        if root.exists():  # an interrupted generation: LeRobot cannot append, so start it again
            shutil.rmtree(root)
        root.parent.mkdir(parents=True, exist_ok=True)
        dataset = generate_dataset(
            root,
            f"local/study_{stage}",
            num_episodes=runs,
            obstacles=obstacles,
            seed=seed,
            robots=self.scale.data_robots,
            frame_stride=self.scale.frame_stride,
            phases=self.scale.phases,
            layout_kwargs={"length_range": self.scale.corridor_length, "max_turns": self.scale.max_turns},
            recovery_runs=recovery_runs,
            end_recovery_runs=end_recovery_runs,
            # every policy the study trains reads 85x64 (vint, gnm and safernav by default, nomad as
            # nomad_policy sets it), as its committed results were made; safernav-sim generate's
            # default 128x96 also covers nomad's own 96x96
            height=schema.DEFAULT_IMAGE_SIZE[0],
            width=schema.DEFAULT_IMAGE_SIZE[1],
        )
        return {"episodes": dataset.num_episodes, "frames": dataset.num_frames, "root": str(root)}

    def stage_data_free(self) -> dict:
        if self.backbone_checkpoint is not None and not self.scale.nomad_steps:
            self.say(f"data_free: not needed, the backbone is given ({self.backbone_checkpoint})")
            return {"skipped": "backbone given"}
        return self._generate(
            "data_free",
            obstacles=False,
            runs=self.scale.free_runs,
            seed=1000 + self.seed,
            recovery_runs=self.scale.recovery_runs,
            end_recovery_runs=self.scale.end_recovery_runs,
        )

    def stage_data_boxes(self) -> dict:
        return self._generate("data_boxes", obstacles=True, runs=self.scale.box_runs, seed=2000 + self.seed)

    def training_seeds(self, stage: str) -> tuple[int, ...]:
        """The lerobot-train seeds of a ``safernav`` stage (before the study's --seed offset)."""
        return self.scale.safernav_seeds if stage == "safernav" else self.scale.seeds_of_ablations

    def checkpoint(self, stage: str, seed: int | None = None) -> Path:
        """The last checkpoint of ``stage``; of a SAFER-Nav stage at training seed ``seed`` (None: its first)."""
        if stage == "backbone" and self.backbone_checkpoint is not None:
            return self.backbone_checkpoint
        directory = stage
        if stage in ABLATIONS:
            directory = f"{stage}/seed{self.training_seeds(stage)[0] if seed is None else seed}"
        return self.stage_dir(directory) / "run" / "checkpoints" / "last" / "pretrained_model"

    def _train(
        self, stage: str, policy: dict, dataset_stage: str, steps: int, *, seed: int = 1000, folder: str = ""
    ) -> dict:
        """lerobot-train with a config file written here (in ``<work>/<stage>/<folder>``, at lerobot-train seed
        ``seed`` + the study's --seed); resumes an interrupted run."""
        import yaml
        from lerobot.configs.policies import PreTrainedConfig

        directory = self.stage_dir(stage) / folder
        directory.mkdir(parents=True, exist_ok=True)
        run_dir = directory / "run"
        log = directory / "train.log"
        save_freq = max(steps // self.scale.checkpoints, 1)
        config = {
            "dataset": {"repo_id": f"local/study_{dataset_stage}", "root": str(self.dataset(dataset_stage))},
            "policy": {
                "device": "cpu",
                "push_to_hub": False,
                "metric_waypoint_spacing": self.scale.spacing,
                "fps": self.scale.fps,
                "scheduler_warmup_steps": max(steps // 10, 1),
                # runs of hundreds of steps: BatchNorm statistics that keep up with the weights
                # (ViNT's 0.01 averages over ~100 steps), and the start-up contexts a 1 Hz
                # context has for its first 5 s in closed loop (see the configs' docstrings)
                "batch_norm_momentum": 0.1,
                "train_on_episode_starts": True,
                "image_encoder": self.scale.image_encoder,
                # the study's threads, whatever else runs beside it (the default follows the load)
                "cpu_threads": self.threads,
                **policy,
            },
            # one loader process beside the training's threads: the data decoding overlaps the step
            "steps": steps,
            "batch_size": self.scale.batch_size,
            "num_workers": 1,
            "log_freq": max(steps // 40, 1),
            "save_freq": save_freq,
            "seed": seed + self.seed,
            "output_dir": str(run_dir),
        }
        settings = {f.name for f in fields(PreTrainedConfig.get_choice_class(policy["type"]))}
        if "batch_norm_momentum" not in settings:
            del config["policy"]["batch_norm_momentum"]  # NoMaD's encoders have GroupNorms
        (directory / "train_config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
        last = run_dir / "checkpoints" / "last"
        if (last / "pretrained_model" / "train_config.json").is_file():
            start = json.loads((last / "training_state" / "training_step.json").read_text())["step"]
            command = [
                str(Path(sys.executable).parent / "lerobot-train"),
                f"--config_path={last / 'pretrained_model' / 'train_config.json'}",
                "--resume=true",
            ]
            self.say(f"{stage}: resuming {run_dir} at step {start}")
        else:
            start = 0
            if run_dir.exists():
                shutil.rmtree(run_dir)  # started but never checkpointed
            command = [
                str(Path(sys.executable).parent / "lerobot-train"),
                f"--config_path={directory / 'train_config.yaml'}",
            ]
        with log.open("a") as handle:
            # read_training_log counts steps from these two lines (LeRobot logs 1,250 as "1K")
            handle.write(f"\n# start step {start}\n# log_freq {config['log_freq']}\n$ {' '.join(command)}\n")
            handle.flush()
            result = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, env=self.environment())
        if result.returncode != 0:
            raise RuntimeError(f"{stage}: lerobot-train failed (exit {result.returncode}); see {log}")
        windows = steps * self.scale.batch_size
        return {
            "checkpoint": str(run_dir / "checkpoints" / "last" / "pretrained_model"),
            "steps": steps,
            "windows": windows,
            "pairs": windows * pairs_per_window(config["policy"]),
        }

    def pair_layout(self) -> dict:
        s = self.scale
        layout = {"contexts_per_window": s.contexts_per_window, "goals_per_context": s.goals_per_context}
        return {k: v for k, v in layout.items() if v is not None}

    def backbone_policy(self) -> dict:
        s = self.scale
        return {
            "type": s.backbone,
            "optimizer_lr": s.backbone_lr,
            **self.pair_layout(),
            **dict(s.backbone_settings),
        }

    def __post_init__(self) -> None:
        if self.backbone_checkpoint is not None:
            self.check_given_backbone()  # at once, not after hours of stages

    def check_given_backbone(self) -> None:
        """Refuse, in one line, a given backbone that is no policy folder or of another type or encoder
        than the scale's."""
        from lerobot_safernav.policies.configuration_navigation import load_policy_config

        given = self.backbone_checkpoint
        if not (given / "config.json").is_file():
            raise FileNotFoundError(
                f"--backbone-checkpoint {given}: no config.json there (not a policy folder)"
            )
        found = load_policy_config(str(self.backbone_checkpoint))
        expected = {"type": self.scale.backbone, "image_encoder": self.scale.image_encoder}
        got = {"type": found.type, "image_encoder": found.image_encoder}
        if got != expected:
            raise ValueError(
                f"--backbone-checkpoint {self.backbone_checkpoint} is a {got} policy; the '{self.scale.name}' "
                f"scale's backbone is {expected}"
            )

    def stage_backbone(self) -> dict:
        if self.backbone_checkpoint is not None:
            return {"given": str(self.backbone_checkpoint), "checkpoint": str(self.backbone_checkpoint)}
        return self._train("backbone", self.backbone_policy(), "data_free", self.scale.backbone_steps)

    def nomad_policy(self) -> dict:
        """NoMaD's network trained as the backbone is: the backbone's encoder (``_train``), pairs, rate,
        schedule and its own settings, at the study's stored 85x64 (every learned method's input)."""
        s = self.scale
        height, width = schema.DEFAULT_IMAGE_SIZE
        return {
            "type": "nomad",
            "optimizer_lr": s.backbone_lr,
            "image_height": height,
            "image_width": width,
            **self.pair_layout(),
            **dict(s.backbone_settings),
            **dict(s.nomad_settings),
        }

    def stage_nomad(self) -> dict:
        """lerobot-train nomad on the backbone's data, then G1's trials on its last checkpoint."""
        from lerobot_safernav.sim.evaluation.benchmark import run_benchmark

        if not self.scale.nomad_steps:
            return {"skipped": f"the '{self.scale.name}' scale trains no NoMaD"}
        info = self._train("nomad", self.nomad_policy(), "data_free", self.scale.nomad_steps)
        g1 = run_benchmark(
            {"nomad": str(self.checkpoint("nomad"))},
            ["nomad"],
            self.benchmark_settings(localization="privileged", **self.gate_episodes()),
            self.out / "gates" / "nomad_g1_privileged",
        )
        return {**info, "g1_privileged": goal_rate_summary(g1)}

    def gate_episodes(self) -> dict:
        """The gates' episodes: every robot of the scale in obstacle-free TE and CY."""
        return dict(
            robots=list(self.scale.robots), obstacles=False, dynamic=[], trials=self.scale.gate_trials
        )

    def _safernav(self, stage: str) -> dict:
        """One fine-tune per training seed of ``stage`` (``<work>/<stage>/seed<N>``, each a resumable part)."""
        policy = {
            "type": "safernav",
            "backbone": self.scale.backbone,
            "vint_checkpoint": str(self.checkpoint("backbone")),
            "optimizer_lr": self.scale.safernav_lr,
            **self.pair_layout(),
            **dict(self.scale.safernav_settings),
            **ABLATIONS[stage],
        }
        seeds = self.training_seeds(stage)
        parts = {
            seed: self.part(
                stage,
                f"seed{seed}",
                lambda seed=seed: self._train(
                    stage, policy, "data_boxes", self.scale.safernav_steps, seed=seed, folder=f"seed{seed}"
                ),
            )
            for seed in seeds
        }
        first = parts[seeds[0]]
        return {
            **{k: v for k, v in first.items() if k in ("steps", "windows", "pairs")},
            "seeds": " ".join(str(seed) for seed in seeds),
            "minutes_per_seed": " ".join(f"{parts[seed].get('seconds', 0) / 60:.1f}" for seed in seeds),
        }

    def stage_safernav(self) -> dict:
        return self._safernav("safernav")

    def stage_safernav_direct(self) -> dict:
        return self._safernav("safernav_direct")

    def stage_safernav_seg(self) -> dict:
        return self._safernav("safernav_seg")

    def distilled(self, stage: str) -> Path:
        """The folder of a camera-only network (stage ``segmenter`` or ``depth``)."""
        return self.stage_dir(stage) / "model"

    def _distill(self, stage: str) -> dict:
        """The distillation of ``stage`` (:data:`DISTILLATIONS`) on ``data_boxes`` at the scale's budget into
        :meth:`distilled`, logged to ``<work>/<stage>/distill.log``; an earlier, interrupted run's folder is
        replaced (``--overwrite``). Returns its budget and held-out numbers."""
        s = self.scale
        if not s.distill_steps:
            return {"skipped": f"the '{s.name}' scale distils no camera-only networks"}
        directory, model = self.stage_dir(stage), self.distilled(stage)
        directory.mkdir(parents=True, exist_ok=True)
        command = [
            sys.executable,
            "-m",
            DISTILLATIONS[stage],
            f"--dataset={self.dataset('data_boxes')}",
            f"--out={model}",
            f"--steps={s.distill_steps}",
            f"--batch-size={s.distill_batch_size}",
            # held-out curve points at half-way and at the end: each one predicts every held-out frame
            f"--eval-every={max(s.distill_steps // 2, 1)}",
            f"--seed={self.seed}",
            f"--threads={self.threads}",
            "--overwrite",
        ]
        log = directory / "distill.log"
        with log.open("a") as handle:
            handle.write(f"\n$ {' '.join(command)}\n")
            handle.flush()
            result = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, env=self.environment())
        if result.returncode != 0:
            raise RuntimeError(
                f"{stage}: {DISTILLATIONS[stage]} failed (exit {result.returncode}); see {log}"
            )
        from lerobot_safernav.segmentation import depth_net, floor_segmenter

        metrics = (floor_segmenter if stage == "segmenter" else depth_net).METRICS_FILE  # the held-out report
        report = json.loads((model / metrics).read_text())
        held_out = report["held_out"]
        measured = (
            {"held_out_iou": round(held_out["iou"], 4), "held_out_rho_mae": round(held_out["rho_mae"], 4)}
            if stage == "segmenter"
            else {
                "held_out_abs_rel_care_range": held_out["care_range"]["abs_rel"],
                "held_out_care_angle_mae": round(held_out["care_angle_mae"], 4),
            }
        )
        return {
            "checkpoint": str(model),
            "steps": s.distill_steps,
            "batch_size": s.distill_batch_size,
            "train_minutes": round(report["train_seconds"] / 60, 1),
            **measured,
        }

    def stage_segmenter(self) -> dict:
        return self._distill("segmenter")

    def stage_depth(self) -> dict:
        return self._distill("depth")

    def camera_settings(self) -> dict:
        """The benchmark settings of the camera-only rows: the distilled segmenter's and depth network's
        specs (none where the scale distils neither)."""
        if not self.scale.distill_steps:
            return {}
        return {
            "segmenter": f"distilled:{self.distilled('segmenter')}",
            "depth": f"distilled:{self.distilled('depth')}",
        }

    def benchmark_settings(self, **overrides):
        from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings

        s = self.scale
        base = dict(
            robots=list(s.robots),
            envs=list(s.envs),
            trials=s.trials,
            dynamic=list(s.dynamic),
            dynamic_robots=["robomaster"],
            seed=self.seed,
            localization=s.benchmark_localization,
            topomap_every=s.topomap_every,
            goal_at_m=s.goal_at_m,
            waypoint_index=s.waypoint_index,
            workers=s.benchmark_workers,
        )
        return BenchmarkSettings(**{**base, **overrides})

    def stage_gates(self) -> dict:
        from lerobot_safernav.sim.evaluation.benchmark import run_benchmark

        baseline = self.scale.backbone
        results = {}
        free = self.gate_episodes()
        for gate, localization in (("g1_privileged", "privileged"), ("g2_topomap", "policy")):
            report = run_benchmark(
                {baseline: str(self.checkpoint("backbone"))},
                [baseline],
                self.benchmark_settings(localization=localization, **free),
                self.out / "gates" / gate,
            )
            results[gate] = goal_rate_summary(report)
        curve = []
        checkpoints = self.stage_dir("backbone") / "run" / "checkpoints"
        # a given backbone has no checkpoints of a run here: its learning curve is its own run's
        trained = sorted(checkpoints.glob("[0-9]*")) if self.backbone_checkpoint is None else []
        for checkpoint in trained:
            step = int(checkpoint.name)
            if checkpoint.resolve() == (checkpoints / "last").resolve():
                rates = results["g1_privileged"]  # the same checkpoint and trials as G1
            else:
                rates = goal_rate_summary(
                    run_benchmark(
                        {baseline: str(checkpoint / "pretrained_model")},
                        [baseline],
                        self.benchmark_settings(localization="privileged", plots=False, **free),
                        self.stage_dir("gates") / f"curve_{step}",
                    )
                )
            pairs = step * self.scale.batch_size * pairs_per_window(self.backbone_policy())
            curve.append({"step": step, "pairs": pairs, **rates})
        results["learning_curve"] = curve
        (self.out / "gates" / "gates.json").write_text(json.dumps(results, indent=1))
        return results

    def _benchmark(self, name: str, methods: list[str], settings, seed: int | None = None) -> dict:
        """``run_benchmark`` into ``<out>/<name>`` (its tables, results and plots), the SAFER-Nav stages'
        checkpoints at training seed ``seed`` (None: each one's first)."""
        from lerobot_safernav.sim.evaluation.benchmark import run_benchmark

        # the benchmark's roles are named as the stages, but for the backbone: its policy type
        checkpoints = {self.scale.backbone: str(self.checkpoint("backbone"))} | {
            stage: str(self.checkpoint(stage, seed)) for stage in ABLATIONS
        }
        checkpoints["nomad"] = str(self.checkpoint("nomad"))
        report = run_benchmark(checkpoints, methods, settings, self.out / name)
        return {"trials": len(report.results), "env_steps": sum(r.steps for r in report.results)}

    def _benchmark_over_seeds(self, stage: str, name: str, methods: list[str], settings) -> dict:
        """Every method on ``settings``'s trials into ``<out>/<name>`` with SAFER-Nav at its first training
        seed, then SAFER-Nav's rows alone (``safernav``, and ``safernav-segmenter`` where ``methods`` has it)
        at each further seed on the same trials (the same benchmark seed: paired with the baselines' runs)
        into ``<out>/<name>/seed<N>``; each run a resumable part."""
        from lerobot_safernav.sim.evaluation.methods import METHODS

        seeds = self.scale.safernav_seeds
        runs = {
            seeds[0]: self.part(
                stage, f"{name}_seed{seeds[0]}", lambda: self._benchmark(name, methods, settings)
            )
        }
        # SAFER-Nav's rows: on the exact masks and, in the camera-only setting, the segmenter's
        seeded = [m for m in methods if METHODS[m].checkpoint == "safernav"]
        if seeded:
            for seed in seeds[1:]:
                runs[seed] = self.part(
                    stage,
                    f"{name}_seed{seed}",
                    lambda seed=seed: self._benchmark(f"{name}/seed{seed}", seeded, settings, seed),
                )
        return {
            "trials": sum(r["trials"] for r in runs.values()),
            "env_steps": sum(r["env_steps"] for r in runs.values()),
        }

    def benchmark_methods(self) -> list[str]:
        """The benchmark stage's rows: SAFER-Nav, the backbone policy and it + CARE (and NoMaD and NoMaD +
        CARE where the scale trains NoMaD), then, where the scale distils the camera-only networks, the same
        methods' camera-only rows (SAFER-Nav on the segmenter's masks, each CARE on the distilled depth)."""
        baseline = self.scale.backbone
        methods = ["safernav", baseline, f"{baseline}+care"]
        if self.scale.nomad_steps:
            methods += ["nomad", "nomad+care"]
        if self.scale.distill_steps:
            methods += ["safernav-segmenter", f"{baseline}+care-camera"]
            methods += ["nomad+care-camera"] if self.scale.nomad_steps else []
        return methods

    def stage_benchmark(self) -> dict:
        """:meth:`benchmark_methods` (SAFER-Nav's rows once per training seed) on every robot in TE and CY, and
        the dynamic scenarios: with the scale's localization into ``<out>/benchmark``, and with privileged
        localization into ``<out>/benchmark_privileged`` where the scale asks for the second run."""
        methods, camera = self.benchmark_methods(), self.camera_settings()
        info = self._benchmark_over_seeds(
            "benchmark", "benchmark", methods, self.benchmark_settings(**camera)
        )
        if self.scale.privileged_benchmark:
            second = self._benchmark_over_seeds(
                "benchmark",
                "benchmark_privileged",
                methods,
                self.benchmark_settings(localization="privileged", **camera),
            )
            info = {
                **info,
                "privileged_trials": second["trials"],
                "privileged_env_steps": second["env_steps"],
            }
        return info

    def random_settings(self, **overrides):
        """The ``random`` stage's benchmark settings: RoboMaster, randomized corridors with OOD boxes."""
        s = self.scale
        base = dict(
            robots=["robomaster"],
            envs=["random"],
            dynamic=[],
            trials=s.random_trials,
            localization=s.random_localization,
            random_length_range=s.random_length,
            goal_at_m=None,
            plots=False,
        )
        return self.benchmark_settings(**{**base, **overrides})

    def stage_random(self) -> dict:
        """Randomized held-out corridors with OOD boxes, one row per method."""
        return self._benchmark_over_seeds(
            "random", "random", list(self.scale.methods_random), self.random_settings()
        )

    def stage_ablation(self) -> dict:
        """Paper §5.4 on the RoboMaster in TE and CY: the full model and both ablations, same trials, at each
        ablation seed (the first into ``<out>/ablation``, others into ``<out>/ablation/seed<N>``)."""
        settings = self.benchmark_settings(robots=["robomaster"], dynamic=[])
        methods = ["safernav", "safernav-direct", "safernav-seg"]
        seeds = self.scale.seeds_of_ablations
        runs = [
            self.part(
                "ablation",
                f"ablation_seed{seed}",
                lambda seed=seed: self._benchmark(
                    "ablation" if seed == seeds[0] else f"ablation/seed{seed}", methods, settings, seed
                ),
            )
            for seed in seeds
        ]
        return {"trials": sum(r["trials"] for r in runs), "seeds": " ".join(map(str, seeds))}

    def stage_report(self) -> dict:
        return write_report(self, [stage for stage in STAGES if stage != "report"])


def pairs_per_window(policy: dict) -> int:
    """(context, goal) pairs per loaded window of a training config's ``policy`` section: its
    ``contexts_per_window`` x ``goals_per_context``, or the policy type's defaults."""
    from lerobot.configs.policies import PreTrainedConfig

    defaults = {f.name: f.default for f in fields(PreTrainedConfig.get_choice_class(policy["type"]))}
    return int(policy.get("contexts_per_window", defaults["contexts_per_window"])) * int(
        policy.get("goals_per_context", defaults["goals_per_context"])
    )


def goal_rate_summary(report) -> dict:
    """Goals, collisions and wall contacts per run and how the runs ended, of a benchmark report's episodes
    pooled, with the same summary of each robot's in ``by_robot`` (the gates judge every robot)."""
    summary = _goal_rates(report.results)
    robots = list(dict.fromkeys(r.robot for r in report.results))
    return {
        **summary,
        "by_robot": {robot: _goal_rates([r for r in report.results if r.robot == robot]) for robot in robots},
    }


def _goal_rates(results) -> dict:
    return {
        "trials": len(results),
        "successes": sum(r.success for r in results),
        "goal_rate": sum(r.success for r in results) / max(len(results), 1),
        "collisions_per_run": sum(r.collisions for r in results) / max(len(results), 1),
        "wall_contacts_per_run": sum(r.wall_contacts for r in results) / max(len(results), 1),
        "end_reasons": {
            k: sum(r.end_reason == k for r in results) for k in sorted({r.end_reason for r in results})
        },
    }


def run_study(
    scale: str,
    out: str | Path,
    work: str | Path,
    *,
    stages: list[str] | None = None,
    redo: list[str] | None = None,
    threads: int = 2,
    seed: int = 0,
    backbone_checkpoint: str | Path | None = None,
) -> Study:
    """Run (or resume) the study; ``redo`` forgets those stages' markers first; ``backbone_checkpoint``
    (a trained policy folder of the scale's backbone type) stands in for stage ``backbone``."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale '{scale}'; expected one of {sorted(SCALES)}")
    unknown = [s for s in (stages or []) + (redo or []) if s not in STAGES]
    if unknown:
        raise ValueError(f"unknown stages {unknown}; expected some of {list(STAGES)}")
    given = Path(backbone_checkpoint) if backbone_checkpoint else None
    study = Study(SCALES[scale], Path(out), Path(work), threads=threads, seed=seed, backbone_checkpoint=given)
    for stage in redo or []:
        study.forget(stage)
    study.run(stages)
    return study
