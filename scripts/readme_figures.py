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
import math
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
OURS = "multichannel"
POSITION, BEARING, DISTANCE = "Position error (cm)", "Bearing error (deg)", "Distance error (cm)"
RANDOMISED = "Randomised physics"


def _stress_row(r: Reports, scene: str, method: str) -> dict[str, str]:
    return r.stress.row(RANDOMISED, scene, method)


def _with_references(r: Reports) -> list[str]:
    return [s for s in SCENES if "no references" not in _stress_row(r, s, OURS)["located / lobe read"]]


def _paper_figures(r: Reports) -> dict[tuple[str, str], str]:
    """(scene, method) -> the source the report gives for the paper's own figures."""
    line = r.accuracy.line(r"^Sources of the paper figures: (.*)\.$")[1]
    out = {}
    for item in line.split("; "):
        m = re.fullmatch(r"([\w-]+) / `([\w-]+)`: (.*?)(?: \(.*\))?", item)
        if m:
            out[(m[1], m[2])] = m[3]
    return out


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
        para("Mean / p90 position error of located targets, nominal beside randomised: the rows of "
             "`reports/accuracy.md` (\"Position error (cm)\", with the papers' own figures from its "
             "*paper* columns) and of `reports/stress.md`. Ours is in bold where it beats the baseline "
             "in the same world."),
        "",
        "| scene | `paper` nominal | `paper` randomised | **`multichannel` (ours)** nominal "
        "| **ours** randomised | reported in the paper |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for scene, (label, base) in SCENES.items():
        cells = []
        for method in (base, OURS):
            nominal = r.accuracy.row(POSITION, scene, method)
            randomised = _stress_row(r, scene, method)
            if "no references" in randomised["located / lobe read"]:
                cells += ["no references", "no references"]
                continue
            n = (num(nominal["mean"]), num(nominal["p90"]))
            mean, _, p90 = parts(randomised["position mean / median / p90 cm"])
            cells += [f"{n[0]:.1f} / {n[1]:.1f} cm", f"{mean:.1f} / {p90:.1f} cm"]
        if cells[2] != "no references":  # ours in bold where it beats the baseline
            for k in (2, 3):
                if num(cells[k]) < num(cells[k - 2]):
                    cells[k] = f"**{cells[k]}**"
        ref = r.accuracy.row(POSITION, scene, base)
        said = [f"{num(ref[k]):.1f} cm {name}" for k, name in
                (("paper mean", "mean"), ("paper p90", "p90"), ("paper max", "max")) if ref[k] != "–"]
        source = sources.get((scene, base), "")
        cells.append(", ".join(said) + f" ({source})" if said else "–")
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def section_stress(r: Reports) -> str:
    scenes = _with_references(r)
    worlds = int(r.stress.line(r"^## Randomised physics .*?(\d+) worlds per scene")[1])
    crashes = int(r.stress.line(r"^Crashes: (\d+)\.")[1])
    shares = {(s, m): num(_stress_row(r, s, m)["located / lobe read"].split("(")[1])
              for s in scenes for m in ("paper", OURS)}
    claim(min(shares.values()) >= 99.95, "paper and ours locate 100 % of the targets whose lobe was read")
    claim(crashes == 0, "no method crashed")
    aoa = _stress_row(r, "paper-3d", "paper-3d-aoa")["located / lobe read"]
    aoa_share = num(aoa.split("(")[1])
    bearings = {(s, m): parts(_stress_row(r, s, m)["bearing mean / median / p90 deg"])[0]
                for s in scenes for m in ("paper", OURS)}
    b = r.stress.line(r"^Bearing of `paper` on paper-2d: ([\d.]+)° mean in the randomised worlds "
                      r"\(per world: ([\d.]+)–([\d.]+)°\) against ([\d.]+)° nominal and ([\d.]+)° measured "
                      r"by Shen et al\. \(§6\.2\); (\d+) % of the randomised spins are within Shen's mean\.")
    world_lo, shen = float(b[2]), float(b[5])
    where = (f"below the mildest of the {worlds} worlds ({world_lo:.2f}°)" if shen < world_lo
             else f"within the family's per-world range ({b[2]}–{b[3]}°)")

    def pos(s: str, m: str) -> float:
        return parts(_stress_row(r, s, m)["position mean / median / p90 cm"])[0]

    def rng(s: str, m: str) -> float:
        return parts(_stress_row(r, s, m)["distance mean / median / p90 cm"])[0]

    flat = "paper-2d"
    claim(pos(flat, OURS) > pos(flat, "paper"),
          "ours does not beat the paper in 2-D in the randomised worlds")
    others = [s for s in scenes if s != flat]
    better = {s: 100 * (1 - pos(s, OURS) / pos(s, "paper")) for s in others}
    claim(min(better.values()) > 0,
          "ours is better than the paper in 3-D, the courier room and the dense shelf")
    claim(rng(flat, OURS) >= 0.95 * rng(flat, "paper"), "ours' ranges are no better than RSSI's on paper-2d")
    nominal_ours = num(r.accuracy.row(POSITION, flat, OURS)["mean"])
    ratio = pos(flat, OURS) / nominal_ours
    inside = {s: num(_stress_row(r, s, OURS)["inside 95 % ellipse"]) for s in scenes}
    claim(all(88 <= v <= 98 for v in inside.values()),
          "the covariances are honest on the family (the 95 % ellipse holds close to 95 %)")
    honest = r.accuracy.table("Are the covariances honest?")
    nominal_inside = {row[0]: num(row[3]) for row in honest[1:] if row[1].strip("`") == OURS}
    wide = {s: v for s, v in nominal_inside.items() if v >= 95}
    narrow = {s: v for s, v in nominal_inside.items() if v < 95}
    claim(bool(wide), "in the nominal world the covariances are conservative")
    except_ = (", except " + ", ".join(f"{x} ({v:.1f} %)" for x, v in narrow.items())) if narrow else ""
    names = {"paper-3d": "3-D", "courier-room": "the courier room", "dense-shelf": "the dense shelf"}
    better_in = [f"{names.get(x, x)} ({better[x]:.0f} %)" for x in others]
    # the two-way cos^q lobe of width W (cos^q(W/2) = 1/2) at the parabola's +-15 deg
    widths = (55.0, 75.0)  # docs/simulator.md, "Randomised physics": two-way beamwidths
    q = [math.log(0.5) / math.log(math.cos(math.radians(w / 2))) for w in widths]
    drop = [-10 * k * math.log10(math.cos(math.radians(15))) for k in q]
    lines = [
        para(f"In the randomised worlds ({worlds * len(scenes)} worlds with references: {len(scenes)} "
             f"scenes × {worlds}, `reports/stress.md`):"),
        bullet("**Nothing is lost to a fragile fit.** `paper` and `multichannel` locate 100 % of the "
               f"targets whose lobe was read, on all {len(scenes)} scenes with references. No method "
               f"crashed (\"Crashes: {crashes}.\"). (`paper-3d-aoa` locates {aoa_share:.0f} %, "
               f"{aoa.split(' (')[0]}: §5.6 idea 1 cannot place tags in line with both antennas, and flags "
               "them `rays_parallel`.)"),
        bullet(f"**Bearing is {min(bearings.values()):.1f}–{max(bearings.values()):.1f}° mean for `paper` "
               f"and ours** (paper-2d `paper`: {b[1]}°, {b[2]}–{b[3]}° per world). Shen's {shen:.2f}° is "
               f"{where}; {b[6]} % of the randomised spins are within it. The paper's ±15° parabola sees "
               f"under 1 dB of a {widths[0]:.0f}–{widths[1]:.0f}° beam's curvature (a two-way cos^q lobe "
               f"of that width falls {drop[1]:.2f}–{drop[0]:.2f} dB at ±15°), the size of the family's "
               "slow fading and multipath ripple (issue 11 fits the whole lobe instead)."),
        bullet("**Ours no longer collapses on real-reader phase, but it does not beat the paper in 2-D "
               f"there**: {pos(flat, OURS):.1f} cm against {pos(flat, 'paper'):.1f} cm on {flat}, while it "
               f"is {min(better.values()):.0f}–{max(better.values()):.0f} % better in "
               + ", ".join(better_in[:-1]) + f" and {better_in[-1]}. Its ranges ({rng(flat, OURS):.1f} cm "
               f"mean on {flat}) are no better than RSSI's ({rng(flat, 'paper'):.1f} cm) once diffuse "
               "multipath bends the phase across the band; the nominal world, with no diffuse multipath, "
               f"makes it look {ratio:.1f}× better ({nominal_ours:.1f} cm) than the randomised worlds do."),
        bullet("**Its covariances are honest on the family**: the 95 % ellipse holds "
               f"{min(inside.values()):.1f}–{max(inside.values()):.1f} % of the errors ("
               + ", ".join(f"{x} {v:.1f} %" for x, v in inside.items()) + "). They are widened by what "
               "the capture's own references show (each reference located against the others), by "
               "correlated fit residuals and by the flatness of the fitted peak. In the nominal world "
               f"they are conservative ({min(wide.values()):.1f}–{max(wide.values()):.1f} % inside)"
               f"{except_} (`reports/accuracy.md`, \"Are the covariances honest?\")."),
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
    for m in ("paper", "paper-3d-aoa", "paper-3d-sphere", "wang", "multichannel"):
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
             "the same run on the same reads: plain `pandas.read_csv` of the capture's reads.csv for "
             "loading, locating and logging, pandas `DataFrame.to_csv` of the same table for writing. "
             "This virtual machine is noisy, and slower machines give other seconds: compare the ratios."),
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
