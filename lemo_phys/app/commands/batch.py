"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

from pathlib import Path

import typer

from lemo_phys.app.clitools import user_errors

#: testing hook: a marker file path; see :attr:`lemo_phys.app.batch.worker.BatchConfig.crash_once_marker`
CRASH_ONCE_ENV = "LEMO_PHYS_BATCH_CRASH_ONCE"


def _parse_stages(text: str) -> tuple[int, ...]:
    from lemo_phys.errors import OptionError

    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise OptionError(f"--stages must look like 1,2,3, got {text!r}") from None


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("batch")
    @user_errors
    def batch_cmd(
        root: Path = typer.Argument(..., help="PROX-layout root with recordings/* (fit + physics per recording) or a folder of motion *.npz (physics + retarget per file)."),
        out: Path = typer.Option(..., "--out", help="Output folder: <item>/..., summary.csv, summary.html."),
        executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
        address: str = typer.Option(None, "--address", help="Ray cluster address (e.g. 127.0.0.1:6379, auto); omitted: a private local Ray instance."),
        jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes (local) / CPUs of the private Ray instance."),
        stages: str = typer.Option("1,2,3", "--stages", help="Fit stages of recording items: 1, 1,2 or 1,2,3."),
        physics: bool = typer.Option(True, "--physics/--no-physics", help="Run the physics checks on each item."),
        simulate: bool = typer.Option(True, "--simulate/--no-simulate", help="Include the PD-tracking simulation check."),
        robot: str = typer.Option(None, "--robot", help="Retarget motion items to this robot (g1, t1, ...)."),
        scene: Path = typer.Option(None, "--scene", help="Scene mesh for every motion item (motion roots only)."),
        evaluate: bool = typer.Option(True, "--eval/--no-eval", help="Score each fit (MPJPE with ground truth, PSKL-J, NonColl)."),
        frames: int = typer.Option(0, "--frames", help="Rendered frames per motion in each physics report (0: none)."),
        retries: int = typer.Option(2, "--retries", help="Reruns of an item whose worker process died."),
    ) -> None:
        """Run fit / physics / retarget over many recordings or motion files; resumable, with a summary table.

        Exit status: 0 when at least one item finished (pass or fail), 1 when every item
        ended in an error, 2 on a usage error.
        """
        import os

        from lemo_phys.app.validate import check_count

        check_count(frames, "--frames", 0)
        check_count(retries, "--retries", 0)
        check_count(jobs, "--jobs", 1)
        from lemo_phys.app.batch.run import run_batch
        from lemo_phys.app.batch.worker import BatchConfig

        cfg = BatchConfig(stages=_parse_stages(stages), evaluate=evaluate, physics=physics, simulate=simulate,
                          frames_to_render=frames, robot=robot, max_retries=retries,
                          crash_once_marker=os.environ.get(CRASH_ONCE_ENV) or None)  # fmt: skip
        res = run_batch(root, out, executor=executor, jobs=jobs, address=address, config=cfg, scene=scene)
        typer.echo(f"{len(res.results)} items: {res.count('pass')} pass, {res.count('fail')} fail, {res.count('error')} error")
        typer.echo(f"wrote {res.summary_csv} and {res.summary_html}")
        if res.all_failed:
            raise typer.Exit(1)
