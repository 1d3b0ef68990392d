"""Rewrite the README's figures from the reports ``make bench`` writes.

    python scripts/readme_figures.py           (make bench runs it after the reports)
    python scripts/readme_figures.py --check   (exit 1, with a diff, if the README is stale)

Every number the README quotes from a benchmark sits between two marker comments,
``<!-- figures:NAME -->`` and ``<!-- /figures:NAME -->``. This script rewrites what is
between them from ``reports/accuracy.md``, ``reports/stress.md``,
``reports/bench-throughput.md`` and ``reports/bench-viewer.md``, and leaves the rest of
the README alone. ``tests/test_readme_figures.py`` checks that the committed README is
what this script writes from the committed reports, so the two cannot drift apart.

The words next to the numbers are part of what is written. Where they judge the numbers
("flatters", "best", "no effect", "U-shape", "honest") the script first checks that the
numbers still say so, and stops with `ClaimBroken`, naming the claim, when they do not:
then a person rewrites the sentence here.

Sections: ``accuracy`` (nominal beside randomised, per scene), ``stress`` (what the
randomised worlds show), ``ablation`` (where the distance error comes from),
``baselines`` (the 3-D variants, Wang's method), ``sweeps`` (the §6.4 trends) and
``speed`` (throughput, Rerun logging, live latency).
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
REPORTS = ROOT / "reports"

MARKER = re.compile(r"<!-- figures:([\w-]+) -->\n(.*?)<!-- /figures:\1 -->", re.S)


class ClaimBroken(RuntimeError):
    """A sentence of the README no longer matches the numbers it sits next to."""


def claim(holds: bool, text: str) -> None:
    if not holds:
        raise ClaimBroken(f"the README says {text!r}, which the reports no longer support; "
                          "rewrite that sentence in scripts/readme_figures.py")


def para(text: str, indent: str = "", first: str | None = None) -> str:
    """``text`` wrapped to the README's width (90), the first line starting with ``first``."""
    return textwrap.fill(" ".join(text.split()), width=90, initial_indent=indent if first is None else first,
                         subsequent_indent=indent, break_long_words=False, break_on_hyphens=False)


def bullet(text: str, level: int = 0) -> str:
    return para(text, "  " * (level + 1), "  " * level + "- ")


# ---------------------------------------------------------------------------- reports


class Report:
    """The tables of one report, each under the heading above it (without the #s)."""

    def __init__(self, path: Path):
        self.path = path
        self.text = path.read_text(encoding="utf-8")
        self.tables: dict[str, list[list[str]]] = {}
        heading, rows = None, None
        for line in self.text.splitlines():
            if line.startswith("#"):
                heading, rows = line.lstrip("#").strip(), None
            elif line.startswith("|") and heading is not None:
                cells = [c.strip() for c in line.strip().strip("|").split("|")]
                if rows is None:
                    rows = self.tables.setdefault(heading, [])
                    rows.append(cells)  # the header
                elif not set("".join(cells)) <= set("-:"):
                    rows.append(cells)
            else:
                rows = None

    def table(self, heading: str) -> list[list[str]]:
        """The rows (header first) of the table under the heading that starts with ``heading``."""
        found = [k for k in self.tables if k.startswith(heading)]
        if len(found) != 1:
            raise KeyError(f"{self.path.name}: {len(found)} tables under a heading '{heading}...'")
        return self.tables[found[0]]

    def row(self, heading: str, *first: str) -> dict[str, str]:
        """The row whose first cells are ``first``, as {header: cell}; a repeated header
        is named after the header before it ('position ... cm nominal')."""
        rows = self.table(heading)
        names: list[str] = []
        for h in rows[0]:
            names.append(f"{names[-1]} {h}" if h in names else h)
        want = tuple(f.replace("`", "") for f in first)
        for r in rows[1:]:
            if tuple(c.replace("`", "") for c in r[:len(first)]) == want:
                return dict(zip(names, r, strict=True))
        raise KeyError(f"{self.path.name}: no row {first} under '{heading}...'")

    def line(self, pattern: str) -> re.Match:
        m = re.search(pattern, self.text, re.M)
        if m is None:
            raise KeyError(f"{self.path.name}: no line matches {pattern!r}")
        return m


def num(cell: str) -> float:
    """The first number of a cell ('71.6', '480/480 (100.0 %)' -> 480, '2.109 (2.868 ...)')."""
    m = re.search(r"-?[\d,]*\.?\d+", cell)
    if m is None:
        raise ValueError(f"no number in {cell!r}")
    return float(m[0].replace(",", ""))


def located(cell: str) -> tuple[int, int]:
    m = re.search(r"(\d+)/(\d+)", cell)
    if m is None:
        raise ValueError(f"no located/total in {cell!r}")
    return int(m[1]), int(m[2])


def parts(cell: str) -> list[float]:
    """'30.4 / 21.9 / 61.1' -> [30.4, 21.9, 61.1]."""
    return [num(p) for p in cell.split("/")]


class Reports:
    def __init__(self, folder: Path = REPORTS):
        self.accuracy = Report(folder / "accuracy.md")
        self.stress = Report(folder / "stress.md")
        self.throughput = Report(folder / "bench-throughput.md")
        self.viewer = Report(folder / "bench-viewer.md")


# ---------------------------------------------------------------------------- sections

#: the README's scenes, in its order: label, the baseline method of the scene
SCENES = {
    "paper-2d": ("paper-2d (Shen §6.1 bookshelf)", "paper"),
    "paper-3d": ("paper-3d (two antennas, 180°)", "paper"),
    "courier-room": ("courier-room (Shen §6.6)", "paper"),
    "dense-shelf": ("dense-shelf (6 cm pitch, 6°/s)", "paper"),
    "wang-room": ("wang-room (Wang §IV; `wang`)", "wang"),
}
OURS = "fused"
POSITION, BEARING, DISTANCE = "Position error (cm)", "Bearing error (deg)", "Distance error (cm)"
RANDOMISED = "Randomised physics"


def _stress_row(r: Reports, scene: str, method: str) -> dict[str, str]:
    return r.stress.row(RANDOMISED, scene, method)


def _with_references(r: Reports) -> list[str]:
    return [s for s in SCENES if "no references" not in _stress_row(r, s, "paper")["located / lobe read"]]


def _paper_figures(r: Reports) -> dict[tuple[str, str], str]:
    """(scene, method) -> the source the report gives for the paper's own figures."""
    line = r.accuracy.line(r"^Sources of the paper figures: (.*)\.$")[1]
    out = {}
    for item in line.split("; "):
        m = re.fullmatch(r"([\w-]+) / `([\w-]+)`: (.*?)(?: \(.*\))?", item)
        if m:
            out[(m[1], m[2])] = m[3]
    return out


def _bound_row(r: Reports, scene: str, method: str, world: str) -> dict[str, str]:
    return r.stress.row("Flags and the bound", scene, method, world)


#: issue 11's targets: `fused` mean error at most this share of `paper`'s, per scene
TARGET_MEAN = {"paper-2d": 0.4, "paper-3d": 0.4, "courier-room": 0.35, "dense-shelf": 0.5}
TARGET_P90 = 0.5


def section_accuracy(r: Reports) -> str:
    shen = r.accuracy.row(BEARING, "paper-2d", "paper")
    nominal_deg, shen_deg = num(shen["mean"]), num(shen["paper mean"])
    randomised_deg = parts(_stress_row(r, "paper-2d", "paper")["bearing mean / median / p90 deg"])[0]
    claim(nominal_deg < shen_deg < randomised_deg,
          "the nominal world flatters: its bearing error is below Shen's, the randomised one above")
    sources = _paper_figures(r)
    out = [
        para("**Your lab will look like the randomised worlds, not the nominal one.** The nominal world is "
             "the one our simulator was built in, and it flatters: `paper`'s bearing on paper-2d is "
             f"{nominal_deg:.2f}° there against {shen_deg:.2f}° measured by Shen et al. in a real lab, and "
             f"{randomised_deg:.2f}° in the randomised family (`reports/accuracy.md`, \"Bearing error "
             "(deg)\"; `reports/stress.md`)."),
        "",
        para("Mean / p90 position error of located targets, nominal (n) and randomised (r): the rows of "
             "`reports/accuracy.md` (\"Position error (cm)\", with the papers' own figures from its "
             "*paper* columns) and of `reports/stress.md` (\"Randomised physics\"). *Bound*: the RMS "
             "Cramér–Rao bound of the targets' positions beside `fused`'s RMS error (`reports/stress.md`, "
             "\"Flags and the bound\"). Ours is in bold where it beats the scene's baseline (`paper`; "
             "`wang` in wang-room) in the same world."),
        "",
        "| scene | `paper` n | `paper` r | `wang` n | `wang` r | **`fused` (ours)** n | **ours** r "
        "| bound n / r (ours RMS) | reported in the paper |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for scene, (label, base) in SCENES.items():
        cells = []
        for method in ("paper", "wang", OURS):
            nominal = r.accuracy.row(POSITION, scene, method)
            randomised = _stress_row(r, scene, method)
            if "no references" in randomised["located / lobe read"] or nominal["mean"] == "–":
                why = "no references" if "no references" in randomised["located / lobe read"] else "–"
                cells += [why, why]
                continue
            n = (num(nominal["mean"]), num(nominal["p90"]))
            mean, _, p90 = parts(randomised["position mean / median / p90 cm"])
            cells += [f"{n[0]:.1f} / {n[1]:.1f}", f"{mean:.1f} / {p90:.1f}"]
        b = 0 if base == "paper" else 2  # ours is compared with the scene's baseline
        if cells[4] not in ("no references", "–") and cells[b] not in ("no references", "–"):
            for k in (4, 5):
                if num(cells[k]) < num(cells[k - 4 + b]):
                    cells[k] = f"**{cells[k]}**"
        bn, br = _bound_row(r, scene, OURS, "nominal"), _bound_row(r, scene, OURS, "randomised")
        if bn["RMS bound cm"] == "–":
            cells.append("–")
        else:
            cells.append(f"{bn['RMS bound cm']} / {br['RMS bound cm']} ({bn['RMS error cm']} / "
                         f"{br['RMS error cm']})")
        ref = r.accuracy.row(POSITION, scene, base)
        said = [f"{num(ref[k]):.1f} cm {name}" for k, name in
                (("paper mean", "mean"), ("paper p90", "p90"), ("paper max", "max")) if ref[k] != "–"]
        source = sources.get((scene, base), "")
        cells.append(", ".join(said) + f" ({source}{'' if base == 'paper' else ', `wang`'})" if said else "–")
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    out += ["", "All figures in cm."]
    return "\n".join(out) + "\n"


def section_stress(r: Reports) -> str:
    scenes = _with_references(r)
    worlds = int(r.stress.line(r"^## Randomised physics .*?(\d+) worlds per scene")[1])
    crashes = int(r.stress.line(r"^Crashes: (\d+)\.")[1])
    shares = {(s, m): num(_stress_row(r, s, m)["located / lobe read"].split("(")[1])
              for s in scenes for m in ("paper", OURS)}
    claim(crashes == 0, "no method crashed")
    bearings = {(s, m): parts(_stress_row(r, s, m)["bearing mean / median / p90 deg"])[0]
                for s in scenes for m in ("paper", OURS)}
    claim(all(bearings[(s, OURS)] < bearings[(s, "paper")] for s in scenes),
          "the whole-lobe fit gives a better bearing than the parabola on every scene")

    def stat(s: str, m: str, world: str, k: int) -> float:
        if world == "randomised":
            return parts(_stress_row(r, s, m)["position mean / median / p90 cm"])[k]
        row = r.accuracy.row(POSITION, s, m)
        return num(row["mean"] if k == 0 else row["p90"])

    ratios, misses = [], []
    for s in scenes:
        for world in ("nominal", "randomised"):
            mean = stat(s, OURS, world, 0) / stat(s, "paper", world, 0)
            p90 = stat(s, OURS, world, 2) / stat(s, "paper", world, 2)
            ratios.append(f"{s} {world} {mean:.2f} / {p90:.2f}")
            if mean > TARGET_MEAN[s]:
                misses.append(f"the mean on {s} {world} ({mean:.3f}, target {TARGET_MEAN[s]:.2f})")
            if p90 > TARGET_P90:
                misses.append(f"the p90 on {s} {world} ({p90:.3f}, target {TARGET_P90:.2f})")
    inside = {s: num(_stress_row(r, s, OURS)["inside 95 % ellipse"]) for s in scenes}
    flags = {s: _bound_row(r, s, OURS, "randomised") for s in scenes}
    nominal_flags = {s: _bound_row(r, s, OURS, "nominal") for s in scenes}
    eff = {s: _bound_row(r, s, OURS, w)["efficiency"] for s in scenes for w in ("randomised",)}
    multi = {s: parts(_stress_row(r, s, "multichannel")["position mean / median / p90 cm"])[0]
             for s in scenes}
    lines = [
        para(f"In the randomised worlds ({worlds * len(scenes)} worlds with references: {len(scenes)} "
             f"scenes × {worlds}, `reports/stress.md`):"),
        bullet("**Nothing is lost to a fragile fit.** Of the targets whose lobe was read, `paper` locates "
               + ", ".join(f"{shares[(s, 'paper')]:.1f} %" for s in scenes) + " and `fused` "
               + ", ".join(f"{shares[(s, OURS)]:.1f} %" for s in scenes) + f" ({', '.join(scenes)}). No "
               f"method crashed (\"Crashes: {crashes}.\")."),
        bullet("**The whole lobe gives the bearing.** `fused` fits the two-way pattern to every read of "
               "the main lobe, its width calibrated on the references, with the references' start offset "
               "and speed error removed: "
               + ", ".join(f"{bearings[(s, OURS)]:.2f}°" for s in scenes) + " mean against `paper`'s "
               + ", ".join(f"{bearings[(s, 'paper')]:.2f}°" for s in scenes) + f" ({', '.join(scenes)})."),
        bullet("**Against issue 11's targets** (`fused` / `paper`, mean / p90; targets: mean ≤ 0.4 on "
               "paper-2d and paper-3d, ≤ 0.35 in the courier room, ≤ 0.5 on the dense shelf, p90 ≤ 0.5): "
               + "; ".join(ratios) + ". "
               + ("Every target is met." if not misses else "Missed: " + "; ".join(misses) + ".")),
        bullet("**Covariances on the family**: the 95 % ellipse holds "
               + ", ".join(f"{s} {v:.1f} %" for s, v in inside.items()) + " of `fused`'s errors (aim "
               "90–98 %" + ("" if all(90 <= v <= 98 for v in inside.values()) else "; missed on "
                           + ", ".join(s for s, v in inside.items() if not 90 <= v <= 98))
               + "). Without two references in a spin (wang-room) nothing measures the errors the fits "
               "cannot see, and `fused` gives no ellipse rather than a false one."),
        bullet("**Flags** (of targets whose error exceeds 3× the scene's median, the share flagged; of "
               "unflagged targets, the share exceeding it; aims ≥ 80 % and < 5 %; then the share of targets "
               "flagged). Randomised: "
               + "; ".join(f"{s} {f['recall']}, {f['missed']} ({f['flags']})" for s, f in flags.items())
               + ". Nominal: "
               + "; ".join(f"{s} {f['recall']}, {f['missed']} ({f['flags']})"
                           for s, f in nominal_flags.items())
               + ". Recall missed in the randomised worlds: "
               + (", ".join(f"{s} ({f['recall']})" for s, f in flags.items()
                            if f["recall"][0].isdigit() and num(f["recall"]) < 80) or "none")
               + ". A flag singles a tag out: what holds for every tag of a capture (references that "
               "disagree, a median 95 % radius over half a metre, no two references to measure the "
               "systematic error) is one warning on the capture "
               "(`Estimates.warnings`), not a flag on each tag; randomised captures warned: "
               + ", ".join(f"{s} {f['warned']}" for s, f in flags.items())
               + ". Where the flags miss a large error, the diagnostics (lobe coverage, scatter, asymmetry, "
               "distortion, carriers off the phase line, RSSI against phase, a fit that does not close, a "
               "wide ellipse) saw nothing wrong: multipath that leaves the lobe and the phase line smooth "
               "but bends them together."),
        bullet("**Efficiency** (Cramér–Rao bound / RMS error, randomised): "
               + ", ".join(f"{s} {v}" for s, v in eff.items()) + ". The bound assumes no multipath and "
               "known carrier offsets, timing and pattern; the gap is mostly multipath on the phase "
               "ranges, which in a vertical shelf's plane sets the height."),
        bullet("`multichannel`, our first estimator (lobe peak of the paper, phase slope), is kept for "
               "comparison: " + ", ".join(f"{s} {v:.1f} cm" for s, v in multi.items())
               + " mean, randomised."),
    ]
    return "\n".join(lines) + "\n"


def section_ablation(r: Reports) -> str:
    a2 = r.accuracy.table("paper-2d, method `paper`")
    a3 = r.accuracy.table("paper-3d, method `paper`")
    seeds = r.accuracy.line(r"^## Where the error comes from \(ablation, seeds ([\d.]+)\)")[1]

    def col(rows: list[list[str]], k: int) -> list[float]:
        return [num(row[k]) for row in rows[1:]]

    pos2, dist2 = col(a2, 2), col(a2, 5)
    pos3 = col(a3, 2)
    steps = [pos2[k] - pos2[k + 1] for k in range(len(pos2) - 1)]
    labels = [row[0] for row in a2[1:]]
    claim(labels[1].startswith("no per-tag gain") and labels[2] == "no floor reflection",
          "the ablation removes the per-tag spread, then the floor")
    claim(max(steps) == steps[1], "the floor reflection is the largest single source of error")
    dist = r.accuracy.row(DISTANCE, "paper-2d", "paper")
    shen_mean = num(r.accuracy.row(POSITION, "paper-2d", "paper")["paper mean"])
    lines = [
        bullet(f"**Distances**: {num(dist['mean']):.1f} cm mean on paper-2d against Shen's "
               f"{num(dist['paper mean']):.1f} cm (`reports/accuracy.md`, \"Distance error (cm)\"). The "
               "two-reference log-distance model (Eq. 11–14) knows nothing of the floor. A concrete floor "
               "(|Γ| ≈ 0.4, ITU-R P.2040, `docs/simulator.md`) adds a two-ray ripple of ±1–2 dB in peak "
               "RSSI that depends on each tag's height; with n ≈ 4 that is about 10 % of the distance. "
               "The ablation (`reports/accuracy.md`, \"Where the error comes from\", seeds "
               f"{seeds}, each row keeping the changes of the rows above) gives `paper` on paper-2d "
               f"{pos2[0]:.1f} cm mean with every effect, {pos2[1]:.1f} cm without the per-tag gain and "
               f"sensitivity spread, and {pos2[2]:.1f} cm with the floor reflection removed as well "
               f"(distance {dist2[0]:.1f} → {dist2[1]:.1f} → {dist2[2]:.1f} cm), against the "
               f"{shen_mean:.1f} cm Shen et al. report; the floor is the largest step. Removing "
               f"everything else leaves {pos2[-1]:.1f} cm. On paper-3d the same two steps take `paper` "
               f"from {pos3[0]:.1f} to {pos3[1]:.1f} to {pos3[2]:.1f} cm."),
    ]
    return "\n".join(lines) + "\n"


def section_baselines(r: Reports) -> str:
    aoa, paper = (r.accuracy.row(POSITION, "paper-3d", m) for m in ("paper-3d-aoa", "paper"))
    sphere = r.accuracy.row(POSITION, "paper-3d", "paper-3d-sphere")
    claim(num(aoa["mean"]) < num(paper["mean"]), "idea 1 (paper-3d-aoa) beats the paper's Eq. 18 in 3-D")
    wang = r.accuracy.row(POSITION, "wang-room", "wang")
    wang_bearing = r.accuracy.row(BEARING, "wang-room", "wang")
    hopping = [s for s in SCENES if s != "wang-room"]
    ranges = [num(r.accuracy.row(DISTANCE, s, "wang")["mean"]) for s in hopping]
    claim(min(ranges) > 100, "on FCC-hopping scenes Wang's dual-frequency range is meaningless")
    lines = [
        bullet("**The 3-D variants inherit the distance errors twice**: Eq. 17's y depends on d1² − d2². "
               "Here idea 1 (`paper-3d-aoa`, bearings crossed) beats the paper's preferred Eq. 18: "
               f"{num(aoa['mean']):.1f} cm mean on paper-3d ({aoa['located']} located) against "
               f"{num(paper['mean']):.1f} cm for `paper` and {num(sphere['mean']):.1f} cm for "
               "`paper-3d-sphere` (`reports/accuracy.md`, \"Position error (cm)\")."),
        bullet("**Wang's method needs a reader whose carriers share a phase offset**. wang-room gives it "
               f"one, as Wang's Fig. 4 measured: {num(wang['mean']):.1f} cm mean there, its error coming "
               "from a bearing bias that a method without references cannot remove (squint plus "
               f"turntable latency; {num(wang_bearing['mean']):.2f}° mean bearing error). On FCC-hopping "
               "scenes every channel has its own offset, as Impinj readers have, and the dual-frequency "
               f"range is meaningless: {min(ranges) / 100:.1f}–{max(ranges) / 100:.1f} m mean distance "
               f"error on {', '.join(hopping)} (`reports/accuracy.md`, \"Distance error (cm)\")."),
    ]
    ours, ours_r = r.accuracy.row(POSITION, "wang-room", OURS), _stress_row(r, "wang-room", OURS)
    if ours["mean"] != "–":
        wang_r = parts(_stress_row(r, "wang-room", "wang")["position mean / median / p90 cm"])[0]
        lines.append(bullet(
            "**Without references `fused` takes Wang's own case**: one offset for all carriers (the "
            "dual-frequency phase slope, ranged only up to the carriers' first alias) and each tag at the "
            "antenna's height, flagged `height_clamped` because it is not measured: "
            f"{num(ours['mean']):.1f} cm mean in wang-room against `wang`'s {num(wang['mean']):.1f} cm, "
            f"{parts(ours_r['position mean / median / p90 cm'])[0]:.1f} cm against {wang_r:.1f} cm "
            "randomised "
            "(`reports/accuracy.md`, \"Position error (cm)\"; `reports/stress.md`). The whole-lobe bearing "
            f"({num(r.accuracy.row(BEARING, 'wang-room', OURS)['mean']):.2f}° mean against "
            f"{num(wang_bearing['mean']):.2f}°) does most of it."))
    return "\n".join(lines) + "\n"


def section_sweeps(r: Reports) -> str:
    heading = r.accuracy.line(r"^## (§6\.4 sweeps \(paper-2d, method `paper`, seeds ([\d.]+)\))")
    seeds = heading[2]

    def rows(key: str) -> list[tuple[str, float, tuple[int, int]]]:
        return [(row[0], num(row[2]) if row[2] != "–" else float("nan"), located(row[1]))
                for row in r.accuracy.table(key)[1:]]

    def note(loc: tuple[int, int]) -> str:
        return "" if loc[0] == loc[1] else f" ({loc[0]}/{loc[1]} located)"

    spacing, distance, refs, speed = rows("spacing"), rows("distance"), rows("references"), rows("speed")
    sp = {v: (m, loc) for v, m, loc in spacing}
    closest = spacing[0]
    claim(closest[1] == max(m for _, m, _ in spacing), "close tags couple: the closest pitch is the worst")
    claim(min(spacing, key=lambda x: x[1])[0] in ("15 cm", "20 cm"),
          "wider grids than 15-20 cm do worse (towards the floor and the shelf ends)")
    d_means = [m for _, m, _ in distance]
    best = d_means.index(min(d_means))
    claim(0 < best < len(d_means) - 1, "the error is U-shaped in the antenna-shelf distance")
    s_means = [m for _, m, _ in speed]
    s_full = all(loc[0] == loc[1] for _, _, loc in speed)
    claim(s_full and max(s_means) - min(s_means) <= 0.1 * min(s_means),
          "no effect of speed: every speed locates every tag, means within 10 %")
    def pair(v: str) -> tuple[tuple[str, str], tuple[str, str]]:
        a, b = v.split(" + ")
        return tuple(a.split("-")), tuple(b.split("-"))  # (height, side) of each reference

    one_height = [(v, loc) for v, _, loc in refs if pair(v)[0][0] == pair(v)[1][0]]
    spanning = [(v, m, loc) for v, m, loc in refs if pair(v)[0][0] != pair(v)[1][0]]
    claim(all(loc[0] == 0 for _, loc in one_height) and all(loc[0] > 0 for _, _, loc in spanning),
          "a pair at one height cannot range; every pair spanning height does")
    diagonal = [x for x in spanning if pair(x[0])[0][1] != pair(x[0])[1][1]]
    vertical = [x for x in spanning if pair(x[0])[0][1] == pair(x[0])[1][1]]
    def at(v: str) -> str:
        return f"{sp[v][0]:.1f} cm at {v}{note(sp[v][1])}"

    def named(x: tuple[str, float, tuple[int, int]]) -> str:
        v, m, loc = x
        return f"{m:.1f} cm ({v}" + ("" if loc[0] == loc[1] else f"; {loc[0]}/{loc[1]} located") + ")"

    loc = {f"{a}/{b}" for _, _, (a, b) in speed}
    lines = [
        bullet(f"**§6.4 trends** (`reports/accuracy.md`, \"§6.4 sweeps\": paper-2d, `paper`, nominal, "
               f"seeds {seeds}):"),
        bullet(f"tag spacing, now that close tags couple: {closest[1]:.1f} cm mean at {closest[0]} pitch, "
               + ", ".join(at(v) for v in ("10 cm", "15 cm", "20 cm")) + " (Shen: 14.24 cm at 5 cm, under "
               "10 cm from 15 cm). Wider grids (" + ", ".join(at(v) for v in ("25 cm", "30 cm"))
               + ") push tags towards the floor and the shelf ends;", 1),
        bullet("the U-shape with antenna–shelf distance: "
               + ", ".join(f"{m:.1f} cm at {v}{note(x)}" for v, m, x in distance) + ";", 1),
        bullet("no effect of speed at " + " / ".join(v.split()[0] for v, _, _ in speed) + " °/s: "
               + " / ".join(f"{m:.1f}" for m in s_means) + f" cm, {' / '.join(sorted(loc))} located at "
               "each;", 1),
        bullet("reference pairs (the paper's two only, `fallback=False`): a pair at one height cannot "
               "range (" + ", ".join(f"{v}: {x[0]}/{x[1]} located" for v, x in one_height) + "); every "
               "pair spanning height does: the diagonals " + " and ".join(named(x) for x in diagonal)
               + ", the vertical pairs " + " and ".join(named(x) for x in vertical) + ".", 1),
    ]
    return "\n".join(lines) + "\n"


def section_speed(r: Reports) -> str:
    t, v = r.throughput, r.viewer
    head = t.line(r"^### Throughput: (\d+) tags x (\d+) reads = ([\d,]+) reads")
    machine = t.line(r"^Machine: (.*?)\. Best of (\d+) \(writes: best of (\d+)\)\.")
    sim_head = t.line(r"^### Simulation: ([\d,]+) tags, one (\d+) s spin")
    sim_best = t.line(r"^Best of (\d+); ([\d,]+) reads of ([\d,]+) tags\.")
    rerun_best = v.line(r"^### Rerun logging.*\n\nBest of (\d+); \.rrd size ([\d.]+ MB)\.")
    rerun_floor = v.line(r"^Floor: .*?, ([\d.]+) s, best of (\d+) in the same run\.")
    per_s = v.line(r"^Reads logged per second: ([\d,]+)\.")[1]
    live = v.line(r"^### Live spin: read-to-log latency \(([\w.-]+), first (\d+) s at (\d+)x real time\)")
    live_n = v.line(r"^([\d,]+) reads in (\d+) batches of ([\d.]+) s, ([\d.]+) s wall; (\d+) tags located, "
                    r"(\d+) of them while the antenna was turning")

    def step(name: str) -> dict[str, str]:
        return t.row("Throughput", name)

    rows = [("write capture", step("write capture")), ("load capture", step("load capture")),
            (f"load capture, {step('load capture, 1,002,000 reads')['step'].split(', ')[1]}",
             step("load capture, 1,002,000 reads"))]
    for m in ("paper", "paper-3d-aoa", "paper-3d-sphere", "wang", "multichannel", "fused"):
        if m == "fused" and not any(row and row[0] == "locate `fused`" for row in t.table("Throughput")):
            continue  # the throughput report predates it
        label = f"locate `{m}`" + (" (ours)" if m == OURS else "")
        rows.append((label, step(f"locate `{m}`")))
    total, flushed = v.row("Rerun logging", "total"), v.row("Rerun logging", "total+flush")
    sim = t.row("Simulation", "simulate")
    out = [
        para(f"`make bench`: {int(head[1]):,} tags × {head[2]} reads = {head[3]} reads; {machine[1]}. "
             f"Loading and locating: best of {machine[2]}; writing: best of {machine[3]}; simulating: best "
             f"of {sim_best[1]}; Rerun logging: best of {rerun_best[1]} (its floor: best of "
             f"{rerun_floor[2]}); the live latency: one run (`reports/bench-throughput.md`, "
             "`reports/bench-viewer.md`). Each time is also a ratio, \"× floor\", to a floor timed in "
             "the same run on the same reads: `pyarrow.csv.read_csv` (multi-threaded) of the capture's "
             "reads.csv for loading, locating and logging, `pyarrow.csv.write_csv` of the same table for "
             "writing. This virtual machine is noisy, and slower machines give other seconds: compare "
             "the ratios."),
        "",
        "| step | seconds | reads/s | × floor |",
        "|---|---:|---:|---:|",
    ]
    for label, row in rows:
        out.append(f"| {label} | {row['seconds']} | {row['reads/s']} | {row['x floor']} |")
    out.append(f"| log to Rerun, all entities and every tag's trace | {total['seconds']} "
               f"({flushed['seconds']} with the .rrd flushed to disk) | {per_s} with the flush | "
               f"{total['x floor']} ({flushed['x floor']}) |")
    out.append(f"| simulate {sim_head[1]} tags in one {sim_head[2]} s spin ({sim_best[2]} reads) | "
               f"{sim['seconds']} | {sim['reads/s']} | {sim['x floor']} |")
    heading = next((k for k in t.tables if k.startswith("Whole processes, ")), None)
    procs = t.table(heading) if heading else []  # (none in a report from before them)
    if procs:
        heading = heading.removeprefix("Whole processes, ")
        out += ["", para(f"Whole processes as a user runs them, on {heading}; each against a Python "
                         "process that only reads the same reads.csv with `pyarrow.csv.read_csv`, run in "
                         "turn with it:"), "",
                "| command | seconds | reads/s | × floor |", "|---|---:|---:|---:|"]
        out += [f"| {r[0]} | {r[1]} | {r[2]} | {r[4]} |" for r in procs[1:]]
    if "x send_columns floor" in total:
        columns = v.line(r"^send_columns floor: one `send_columns` of ([\d,]+) scalars.*?flushed, ([\d.]+) s")
        out += ["", para(f"Logging to Rerun is also {total['x send_columns floor']} × "
                         f"({flushed['x send_columns floor']} × with the flush) one `send_columns` call of "
                         f"{columns[1]} scalars, an RSSI and a phase per read, flushed to an .rrd "
                         f"({columns[2]} s in the same run): the traces take most of it, one call per "
                         "series of each tag.")]
    lat = {k: v.row("Live spin", k) for k in ("median", "p95", "max")}
    out += [
        "",
        para("The simulation's floor is the vectorised numpy toy model of the throughput capture drawing "
             f"as many reads ({sim_head[1]} tags × {round(num(sim_best[2]) / num(sim_head[1]))}); the "
             "simulator also runs every tag's link on its MAC grid, multipath and the Gen2 inventory, so "
             "that ratio is large by design."),
        "",
        para(f"Live, a simulated {live[1].removesuffix('.json')} spin at {live[3]}× real time streamed to "
             f"Rerun in {live_n[3]} s batches: read-to-log latency median {lat['median']['ms']} ms, p95 "
             f"{lat['p95']['ms']} ms, max {lat['max']['ms']} ms. The batch wait is included; alone it is "
             f"the floor (a logger that took no time would show {lat['median']['floor ms']}, "
             f"{lat['p95']['floor ms']} and {lat['max']['floor ms']} ms), so {lat['median']['x floor']}, "
             f"{lat['p95']['x floor']} and {lat['max']['x floor']} × floor. In those {live[2]} s "
             f"{live_n[5]} tags were located, {live_n[6]} of them while the antenna was still turning, "
             "once the beam had passed the last reference."),
    ]
    return "\n".join(out) + "\n"


SECTIONS: dict[str, Callable[[Reports], str]] = {
    "accuracy": section_accuracy,
    "stress": section_stress,
    "ablation": section_ablation,
    "baselines": section_baselines,
    "sweeps": section_sweeps,
    "speed": section_speed,
}


def render(readme: str, reports: Reports) -> str:
    """``readme`` with every marked section rewritten from ``reports``. Raises
    ValueError for an unknown or missing section, `ClaimBroken` for a sentence the
    numbers no longer support."""
    found = [m[1] for m in MARKER.finditer(readme)]
    unknown = sorted(set(found) - set(SECTIONS))
    missing = sorted(set(SECTIONS) - set(found))
    if unknown or missing or len(found) != len(set(found)):
        raise ValueError(f"README markers: unknown {unknown}, missing {missing}, found {found}")
    return MARKER.sub(lambda m: f"<!-- figures:{m[1]} -->\n{SECTIONS[m[1]](reports)}<!-- /figures:{m[1]} -->",
                      readme)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the README is stale")
    p.add_argument("--readme", type=Path, default=README)
    p.add_argument("--reports", type=Path, default=REPORTS)
    a = p.parse_args(argv)
    old = a.readme.read_text(encoding="utf-8")
    try:
        new = render(old, Reports(a.reports))
    except (ClaimBroken, KeyError, ValueError) as e:
        print(f"readme_figures: {e}", file=sys.stderr)
        return 2
    if new == old:
        print(f"{a.readme}: figures up to date")
        return 0
    if a.check:
        sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), new.splitlines(True),
                                                   str(a.readme), "from the reports"))
        return 1
    a.readme.write_text(new, encoding="utf-8")
    print(f"{a.readme}: figures rewritten from {a.reports}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
