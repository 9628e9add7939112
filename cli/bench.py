"""``laqa bench``: the paper's end-to-end tables and figures, measured in process."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command("bench")
    def bench(
        seeds: Annotated[
            int | None, typer.Option(min=1, help="Seeds per table (default 20).")
        ] = None,
        quick: Annotated[
            bool,
            typer.Option(help="3 seeds per town (Table VI: 1), full flights."),
        ] = False,
        first_seed: Annotated[
            int, typer.Option(min=0, help="Seeds are FIRST_SEED, FIRST_SEED + 1, ...")
        ] = 0,
        perception: Annotated[
            str, typer.Option(help="Caption model of the simulator: vlm (default) or clean.")
        ] = "vlm",
        confirm: Annotated[
            bool,
            typer.Option(
                help="Run the pre-registered confirmatory seeds (benchmarks/prereg.md); "
                "refused without it."
            ),
        ] = False,
        out: Annotated[Path, typer.Option(help="Where tables and PNGs go.")] = Path(
            "benchmarks/results"
        ),
        town05_seeds: Annotated[
            int | None, typer.Option(min=1, help="Seeds for Tables V/VI (default: --seeds).")
        ] = None,
        table: Annotated[
            list[str] | None,
            typer.Option(
                help="Subset: III, V, VI, 8, 10 (repeatable; default all); VII, VIII: the "
                "campus tables (paper §VI: methods, model sensitivity), run on their own."
            ),
        ] = None,
        figure: Annotated[
            list[str] | None,
            typer.Option(
                help="14: the campus QoM / GAE matrices and redundancy ablation; 15: the "
                "campus pilot-ratio study."
            ),
        ] = None,
        frames: Annotated[
            int | None,
            typer.Option(min=20, help="Campus (VII, 14, 15): frames per UAV (default 2000)."),
        ] = None,
        campus_candidates: Annotated[
            str,
            typer.Option(help="Table VII: candidates 'others' (outside M0) or 'all' (M0's too)."),
        ] = "others",
        table8_answerer: Annotated[
            list[str] | None,
            typer.Option(
                help="Table VIII rows: extractive, SmolLM2-135M (repeatable; default both)."
            ),
        ] = None,
        table6_seeds: Annotated[
            int | None,
            typer.Option(min=1, help="Seeds for Table VI's 1000/1500-frame rows."),
        ] = None,
        name: Annotated[
            str | None,
            typer.Option(
                help="Output file stem (default e2e_tables, or e2e_tables_town05 "
                "without Table III)."
            ),
        ] = None,
        diagnose: Annotated[
            bool, typer.Option(help="Table V's per-UAV marginal values (one QA set each).")
        ] = True,
        qa: Annotated[
            bool,
            typer.Option(
                "--qa", help="Open-world /ask accuracy per family on the report seeds instead."
            ),
        ] = False,
        qa_split: Annotated[
            str,
            typer.Option(
                help="Seeds of the --qa run: report (20-22), confirm (30-32, a fresh check "
                "after changes), dev (0-2) or calibration (10-11)."
            ),
        ] = "report",
        qa_http: Annotated[
            bool,
            typer.Option(
                "--qa-http",
                help="With --qa: as a user gets it (benchmarks/qa_http.py): frames uploaded "
                "over HTTP into a fresh stack per scenario, the persisted object index, /ask "
                "over HTTP; --qa-split fresh50 (50-52, the default), fresh60 (60-62), "
                "fresh70 (70-72), fresh80 (80-82) or calibration (10-11).",
            ),
        ] = False,
    ) -> None:
        """Table III (Town04), Table V/VI (dynamic Town05), Fig. 8 (μ region, P_sum sweep) and
        Fig. 10 (MRC vs IRC); Markdown + PNG in OUT."""
        import sys

        from rich.console import Console
        from rich.markdown import Markdown

        from benchmarks.tables import Config, SeedBlockRefused, run

        if perception not in ("vlm", "clean"):
            raise typer.BadParameter("must be vlm or clean", param_hint="--perception")
        console = Console()
        if qa_http:
            from benchmarks.qa_http import SPLITS

            qa_split = "fresh50" if qa_split == "report" else qa_split  # its first block
        else:
            from benchmarks.qa_open import SPLITS

        if qa_split not in SPLITS:
            raise typer.BadParameter(f"must be one of {', '.join(SPLITS)}", param_hint="--qa-split")
        if qa:  # benchmarks/qa_open.py: per-family accuracy, confidently wrong, bootstrap CIs
            if qa_http:
                from benchmarks.qa_http import run as run_qa
            else:
                from benchmarks.qa_open import run as run_qa

            with console.status("open-world QA benchmark running…") as status:
                res = run_qa(split=qa_split, out=out, say=lambda m: status.update(m))
            console.print(Markdown(res["markdown"]))
            return
        if set(table or []) & {"VII", "VIII"} or figure:
            if campus_candidates not in ("others", "all"):
                raise typer.BadParameter("must be others or all", param_hint="--campus-candidates")
            _campus(
                table, figure, seeds, first_seed, frames, confirm, perception, out, console,
                campus_candidates, table8_answerer,
            )  # fmt: skip
            return
        config = Config.make(
            first_seed=first_seed,
            perception=perception,
            confirm=confirm,
            seeds=seeds,
            quick=quick,
            tables=table,
            town05_seeds=town05_seeds,
            name=name,
            diagnose=diagnose,
            table6_seeds=table6_seeds,
        )
        config.command = "laqa bench " + " ".join(sys.argv[2:])
        try:
            if console.is_terminal:
                with console.status("benchmark running…") as status:
                    result = run(out, config, say=lambda m: (console.log(m), status.update(m)))
            else:  # piped or in CI: plain lines, flushed, so progress shows as it happens
                result = run(out, config, say=lambda m: print(m, flush=True))
        except SeedBlockRefused as e:
            raise typer.BadParameter(str(e), param_hint="--first-seed / --confirm") from e
        console.print(Markdown(result["markdown"]))
        console.print("written: " + ", ".join(result["files"].values()))


def _campus(
    table: list[str] | None,
    figure: list[str] | None,
    seeds: int | None,
    first_seed: int,
    frames: int | None,
    confirm: bool,
    perception: str,
    out: Path,
    console: object,
    candidates: str = "others",
    answerers: list[str] | None = None,
) -> None:
    """``--table VII`` / ``VIII``, ``--figure 14`` / ``15``: the campus (``benchmarks.campus*``)."""
    import sys

    from rich.markdown import Markdown

    from benchmarks.campus import run_table7
    from benchmarks.campus_fig14 import run_fig14
    from benchmarks.campus_fig15 import run_fig15
    from benchmarks.campus_setup import CampusConfig
    from benchmarks.campus_table8 import ANSWERERS, run_table8
    from benchmarks.prereg import SeedBlockRefused

    known = [name for name, _ in ANSWERERS]
    if answerers and set(answerers) - set(known):
        raise typer.BadParameter(
            f"must be among {', '.join(known)}", param_hint="--table8-answerer"
        )
    other = [t for t in table or [] if t not in ("VII", "VIII")]
    bad = [f for f in figure or [] if f not in ("14", "15")]
    if other or bad:
        raise typer.BadParameter(
            "VII, VIII and figures 14, 15 run on their own (the campus); got also "
            + ", ".join(other + bad),
            param_hint="--table / --figure",
        )
    config = CampusConfig(
        seeds=seeds or 20,
        first_seed=first_seed,
        frames=frames,
        confirm=confirm,
        perception=perception,
        candidates=candidates,
        command="laqa bench " + " ".join(sys.argv[2:]),
    )
    say = lambda m: print(m, flush=True)  # noqa: E731
    try:
        results = []
        if table and "VII" in table:
            results.append(run_table7(out, config, say=say))
        if table and "VIII" in table:
            kw = {"answerers": answerers} if answerers else {}
            results.append(run_table8(out, config, say=say, **kw))
        if figure and "14" in figure:
            results.append(run_fig14(out, config, say=say))
        if figure and "15" in figure:
            results.append(run_fig15(out, config, say=say))
    except SeedBlockRefused as e:
        raise typer.BadParameter(str(e), param_hint="--first-seed / --confirm") from e
    for res in results:
        console.print(Markdown(res["markdown"]))  # type: ignore[attr-defined]
        console.print("written: " + ", ".join(res["files"].values()))  # type: ignore[attr-defined]
