"""The accuracy part of bench/bench_replay.py: R̄ and α of what `uvs replay` writes, against the
rendered truth (the true A and poses, used only to score).

Scored: the default replay (tracking) on each rig's 90-frame rgb8 bench log; and, for the shipped
two-face rig, the default replay and `--no-track` on its bench log and on the *resting scene*: the
same approach in the first 80 % of 90 frames, then 18 frames at the goal that differ from the
desired image (the last) by noise only. There a corner refined differently when tracked than when
detected shows as a rotation that --no-track has not: the verdict (`tracking_verdict`) asks the
default replay to stay within REST_AIM_DEG of --no-track at rest and its whole-log median within
WHOLE_AIM × --no-track's.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import replay_logs as br  # noqa: E402

HEAD = "## Accuracy of what the replay writes"
SHIPPED = "two-face 6×6 DICT_5X5_100"   # the rig the resting scene and --no-track are scored on
REST_FRACTION = 0.2                     # the last 20 % of the frames at the goal
REST_AIM_DEG = 0.01                     # tracked at rest within this of --no-track (median of the resting frames)
WHOLE_AIM = 1.05                        # tracked whole-log median at most this × --no-track's
DEFAULT, NO_TRACK = "default (tracking)", "--no-track"


def n_rest() -> int:
    return int(round(REST_FRACTION * br.N_FRAMES))


def rest_poses() -> list:
    """The resting scene: the bench approach in the first 80 % of the frames, then the goal."""
    moving = br.tools().trajectory(br.N_FRAMES - n_rest())
    return moving + [moving[-1]] * n_rest()


def scenes() -> list[dict]:
    """What is scored: {label, rig, path, config, poses, extra (replay options), rest (score the
    resting frames)}; only the logs needed are rendered (the rgb8 ones, and the resting scene)."""
    mg = br.tools()
    out = []
    for rig, (stem, target) in br.RIGS.items():
        cfg = br.config_for(stem, target)
        path = br.OUT / f"{stem}_{br.N_FRAMES}_rgb8.mcap"
        br.make_log(path, target, br.N_FRAMES, False)
        bench = f"{rig}, {br.N_FRAMES} frames rgb8"
        modes = [(DEFAULT, [])] + ([(NO_TRACK, ["--no-track"])] if rig == SHIPPED else [])
        out += [{"label": f"{bench}, {name}", "rig": rig, "path": path, "config": cfg,
                 "poses": mg.trajectory(br.N_FRAMES), "extra": extra, "rest": False} for name, extra in modes]
        if rig == SHIPPED:
            # the long log: the causal Â settles on it (vision.camera.SETTLED_SIGMA), which the
            # 90-frame ones are too short for
            long_log = br.OUT / f"{stem}_{br.N_LONG}_jpeg.mcap"
            br.make_log(long_log, target, br.N_LONG, True)
            out.append({"label": f"{rig}, {br.N_LONG} frames jpeg, {DEFAULT}", "rig": rig, "path": long_log,
                        "config": cfg, "poses": mg.trajectory(br.N_LONG), "extra": [], "rest": False})
            rest = br.OUT / f"{stem}_{br.N_FRAMES}_rgb8_rest.mcap"
            br.make_log(rest, target, br.N_FRAMES, False, rest_poses())
            out += [{"label": f"{rig}, resting scene, {name}", "rig": rig, "path": rest, "config": cfg,
                     "poses": rest_poses(), "extra": extra, "rest": True} for name, extra in modes]
    return out


def score(sc: dict) -> dict[str, float]:
    """Replay ``sc``'s log as `uvs replay` does (a whole process, -j 2) and score its /uvs/state."""
    from uvs_cli.logs.readback import read_derived
    from uvs_cli.sim.render import corner_depths
    from uvs_cli.vision.target import load_target

    mg = br.tools()
    Ai = np.linalg.inv(br.A_BENCH)
    target = load_target(br.RIGS[sc["rig"]][1])
    ids, bi = list(target.coplanar.corner_ids), target.coplanar.board_index
    poses = sc["poses"]
    R_d, t_d = poses[-1]
    z_d = corner_depths(target, mg.placements(), bi, R_d, t_d)[ids]
    with tempfile.TemporaryDirectory(dir=br.OUT) as tmp:
        out = Path(tmp) / "o.uvs.mcap"
        subprocess.run([sys.executable, "-m", "uvs_cli", "replay", str(sc["path"]), "-c", str(sc["config"]),
                        "-o", str(out), "-j", "2", *sc["extra"]], check=True, capture_output=True)
        states = read_derived(out)["/uvs/state"]
    rot, alpha, rest = [], [], []
    for k, st in enumerate(states[:-1]):           # the last is the desired image itself
        if not st["valid"]:
            continue
        U, _, Vt = np.linalg.svd(Ai @ np.asarray(st["rbar"]).reshape(3, 3) @ br.A_BENCH)
        chord = np.linalg.norm(U @ Vt - poses[k][0] @ R_d.T) / (2 * np.sqrt(2))
        rot.append(np.degrees(2 * np.arcsin(min(chord, 1.0))))
        if sc["rest"] and k >= br.N_FRAMES - n_rest():
            rest.append(rot[-1])
        z_c = corner_depths(target, mg.placements(), bi, *poses[k])[ids]
        alpha.extend(np.abs(np.asarray(st["alpha"]) / (z_d / z_c) - 1.0) * 100)
    return {"frames": len(rot), "rot_median": float(np.median(rot)), "rot_p90": float(np.percentile(rot, 90)),
            "rot_max": float(np.max(rot)), "alpha_median": float(np.median(alpha)),
            "alpha_p90": float(np.percentile(alpha, 90)),
            "rest_median": float(np.median(rest)) if rest else float("nan")}


def accuracy() -> dict[str, dict[str, float]]:
    """Every scene's scores, by label."""
    return {sc["label"]: score(sc) for sc in scenes()}


def tracking_verdict(acc: dict[str, dict[str, float]]) -> tuple[bool, str]:
    """Whether tracking cost accuracy on the resting scene: its resting frames within REST_AIM_DEG
    of --no-track's, its whole-log median within WHOLE_AIM × --no-track's."""
    trk, det = acc[f"{SHIPPED}, resting scene, {DEFAULT}"], acc[f"{SHIPPED}, resting scene, {NO_TRACK}"]
    d_rest = trk["rest_median"] - det["rest_median"]
    ratio = trk["rot_median"] / det["rot_median"]
    ok = bool(abs(d_rest) <= REST_AIM_DEG and ratio <= WHOLE_AIM)
    return ok, (f"on the resting scene the default replay (tracking) within {REST_AIM_DEG}° of --no-track "
                f"at rest ({d_rest:+.5f}°) and its whole-log median within {100 * (WHOLE_AIM - 1):.0f} % "
                f"({100 * (ratio - 1):+.1f} %)")


def accuracy_lines(acc: dict[str, dict[str, float]]) -> list[str]:
    lines = [f"{HEAD} (R̄ and α of OUT against the rendered truth)", "",
             "| log | frames | R̄ error median ° | p90 ° | max ° | median ° at rest | α error median % | p90 % |",
             "|---|---|---|---|---|---|---|---|"]
    for k, v in acc.items():
        at_rest = "—" if np.isnan(v["rest_median"]) else f"{v['rest_median']:.4f}"
        lines.append(f"| {k} | {v['frames']} | {v['rot_median']:.4f} | {v['rot_p90']:.4f} | {v['rot_max']:.4f} | "
                     f"{at_rest} | {v['alpha_median']:.3f} | {v['alpha_p90']:.3f} |")
    ok, text = tracking_verdict(acc)
    lines += ["", "(`uvs replay -j 2` as shipped, a whole process; the true A and poses score only; the desired "
              "image itself, exact by construction, is left out. The resting scene: the same approach in "
              f"{br.N_FRAMES - n_rest()} frames, then {n_rest()} frames at the goal that differ from the desired "
              "image (the last) by noise only; 'at rest' scores those. bench/bench_vision.py and "
              "bench/bench_scenes.py measure the estimators on other scenes.)", "",
              f"Aim: {text} — {'met' if ok else 'MISSED'}.", ""]
    return lines


def replace_section(text: str, lines: list[str]) -> str:
    """``text`` with its accuracy section replaced by ``lines`` (appended when it has none)."""
    if HEAD in text:
        a = text.index(HEAD)
        b = text.find("\n## ", a + len(HEAD))
        return text[:a] + "\n".join(lines) + ("\n" + text[b + 1:] if b >= 0 else "\n")
    return text.rstrip("\n") + "\n\n" + "\n".join(lines) + "\n"


def write_accuracy_only() -> int:
    """The accuracy table alone, replacing its section of br.RESULTS (the other sections stay);
    1 when tracking missed its aim on the resting scene."""
    acc = accuracy()
    lines = accuracy_lines(acc)
    print("\n".join(lines))
    br.RESULTS.parent.mkdir(parents=True, exist_ok=True)
    br.RESULTS.write_text(replace_section(br.RESULTS.read_text() if br.RESULTS.exists() else "", lines))
    return 0 if tracking_verdict(acc)[0] else 1
