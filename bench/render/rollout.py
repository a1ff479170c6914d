"""One grasp's simulated hold, direction by direction, as frames.

    r = render_rollout("results/reference/ci", method="dgtr", code="proc-mug-101", grasp=6)
    r.save("out/")   # dgtr_proc-mug-101_6_rollout.png (6 columns x frames rows) and .gif

The grasp is judged again with the run's protocol (from its manifest): input checks,
penetration gate and squeeze targets (:func:`sim_eval.physics.hold.prepare_grasps`), one
scene, then :func:`sim_eval.physics.simulate.hold_directions` with a recorder on its
``on_chunk`` hook that keeps ``qpos`` after every chunk (``check_every`` steps). Each
direction's clip starts at the settled state (t = 0) and shows ``frames`` evenly spaced
times up to when the last direction was decided (at most ``hold_time``), each labelled
with the object's displacement from its settled position; a direction the judge stopped early (slipped, lost contact)
shows its last state from then on, labelled with when and why. ``full_hold=True`` turns
off early exit, early success and the settle's early end, to watch the whole hold (the outcome may then differ
in detail from the run's). The camera stays fixed in the palm frame, so the object's
motion relative to the hand is what moves. The rerun's outcome is compared with the
run's ``grasps.csv`` row (:attr:`Rollout.matches_run`).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from bench.render.backends import make_painter, select_backend
from bench.render.grid import HAND_VIEW_POINTS, grasp_camera
from bench.render.layout import label_tile, sheet_of
from bench.render.outcome import COLOURS, REASON_WORDS, category_of, outcome_of, pretty_direction
from bench.render.run_folder import RunFolderView
from dgtr.errors import UsageError
from sim_eval.physics.protocol import DIRECTION_NAMES

__all__ = ["Rollout", "render_rollout", "record_hold"]


@dataclasses.dataclass
class Rollout:
    """``strip (H, W, 3)``: rows = times, columns = the six directions; ``frames``: one
    ``(h, w, 3)`` sheet of the six directions per time (the GIF); ``held (6,)`` bool and
    ``reason (6,)`` of the rerun; ``run_held (6,)`` from ``grasps.csv``; ``name``: file stem;
    ``images (T, 6, S, S, 3)`` uint8: the unlabelled renders (time, direction)."""

    strip: np.ndarray
    frames: list
    held: np.ndarray
    reason: np.ndarray
    run_held: np.ndarray
    name: str
    images: np.ndarray

    @property
    def matches_run(self) -> bool:
        return bool((self.held == self.run_held).all())

    def save(self, out_dir: str | Path, *, frame_ms: int = 300) -> tuple[Path, Path]:
        """Write ``<name>_rollout.png`` and ``<name>_rollout.gif`` in ``out_dir``."""
        from PIL import Image

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        png, gif = out / f"{self.name}_rollout.png", out / f"{self.name}_rollout.gif"
        Image.fromarray(self.strip).save(png, optimize=True)
        imgs = [Image.fromarray(f).quantize(colors=96, method=Image.Quantize.MEDIANCUT) for f in self.frames]
        imgs[0].save(gif, save_all=True, append_images=imgs[1:], duration=frame_ms, loop=0, optimize=True)
        return png, gif


def record_hold(scene, prep, *, index: int = 0) -> tuple[dict, list[tuple[int, float, np.ndarray]]]:
    """Run the hold test of grasp ``index`` of ``prep`` on ``scene``, recording
    ``(phase, time s, qpos (nq,))`` after every chunk (phase -1: settling, else the
    direction). Returns ``(hold_directions' result, records)``."""
    from sim_eval.physics.simulate import hold_directions

    records = []
    d = scene.data

    def on_chunk(phase: int) -> None:
        records.append((phase, float(d.time), d.qpos.copy()))

    b = index
    result = hold_directions(scene, start_joints=prep.start[b], target_joints=prep.target[b],
                             R_palm_obj=prep.R_palm_obj[b], t_palm_obj=prep.t_palm_obj[b],
                             ramp=None if prep.ramp is None else prep.ramp[b], on_chunk=on_chunk)
    return result, records


def _clip(records, k: int, times: np.ndarray) -> list[tuple[float, np.ndarray, bool]]:
    """Direction ``k``'s state at each of ``times`` (s after settling): ``(t, qpos, ended)``."""
    settle = [r for r in records if r[0] == -1]
    own = [r for r in records if r[0] == k]
    if not settle:
        raise RuntimeError("the hold test recorded no settling step")
    t0, q0 = settle[-1][1], settle[-1][2]
    seq = [(0.0, q0)] + [(t - t0, q) for _, t, q in own]
    out = []
    for t in times:
        j = max(i for i, (ti, _) in enumerate(seq) if ti <= t + 1e-9)
        out.append((seq[j][0], seq[j][1], j == len(seq) - 1 and t >= seq[-1][0] - 1e-9 and len(seq) > 1))
    return out


def render_rollout(run_dir, *, method: str, code: str, grasp: int, size: int = 160, frames: int = 8,
                   backend: str = "auto", full_hold: bool = False) -> Rollout:
    """Rerun and draw grasp ``grasp`` of ``method`` on ``code`` (module doc); ``size``:
    tile pixels; ``frames``: times per direction (>= 2)."""
    from dgtr.hand.model import HandModel
    from sim_eval.physics.hold import JudgeHands, prepare_grasps
    from sim_eval.physics.scene import build_scene

    if frames < 2:
        raise ValueError(f"frames: expected >= 2, got {frames}")
    chosen = select_backend(backend)
    run = run_dir if isinstance(run_dir, RunFolderView) else RunFolderView.open(Path(run_dir))
    grasps, rows = run.grasps(method, code)
    if not 0 <= grasp < len(grasps):
        raise UsageError(f"grasp {grasp}: {method} on {code} has grasps 0..{len(grasps) - 1}")
    row = rows[grasp]
    label, _ = outcome_of(row)
    if category_of(row) in ("penetration", "invalid_input"):
        raise UsageError(f"grasp {grasp} of {method} on {code}: {label}, never simulated, so there is no hold "
                         f"to show (`bench render` draws its pose)")
    protocol = run.protocol
    if full_hold:
        protocol = protocol.replace(early_exit=False, early_success=False, settle_rest_speed=0.0)
    obj = run.load_object(code)
    g = grasps[grasp:grasp + 1]
    prep = prepare_grasps(obj, g, protocol=protocol, hands=JudgeHands())
    if prep.reason[0]:
        raise UsageError(f"grasp {grasp} of {method} on {code}: refused on rerun ({prep.reason[0]}), "
                         "nothing to simulate")
    scene = build_scene(obj.scaled_pieces(float(g.scale[0])), scale=float(g.scale[0]), protocol=protocol)
    result, records = record_hold(scene, prep)
    camera, _ = grasp_camera(HandModel(n_surface_points=HAND_VIEW_POINTS, dtype=torch.float64), obj, g)
    camera = camera.zoomed(1.3 if full_hold else 1.0)
    painter = make_painter(chosen, obj=obj, scale=float(g.scale[0]), protocol=protocol, size=size, scene=scene)
    settled_t = max(t for p, t, _ in records if p == -1)
    t_end = max([t - settled_t for p, t, _ in records if p >= 0] + [protocol.check_every * protocol.timestep])
    times = np.linspace(0.0, min(t_end, protocol.hold_time), frames)
    clips = [_clip(records, k, times) for k in range(len(DIRECTION_NAMES))]
    hand_adr, a = scene.hand_qpos_adr, scene.object_qpos_adr
    tiles = [[None] * len(DIRECTION_NAMES) for _ in times]
    images = np.zeros((len(times), len(DIRECTION_NAMES), size, size, 3), np.uint8)
    try:
        for k, clip in enumerate(clips):
            held, reason = bool(result["held"][k]), str(result["reason"][k])
            d = pretty_direction(DIRECTION_NAMES[k])
            colour = COLOURS["held"] if held else COLOURS["none"]
            p0 = clip[0][1][a:a + 3]
            for j, (t, qpos, ended) in enumerate(clip):
                cm = 100 * float(np.linalg.norm(qpos[a:a + 3] - p0))
                image = painter.draw_qpos(qpos, camera) if chosen == "mujoco" else \
                    painter.draw(scene.hand_qpos(qpos[hand_adr]), _pose(qpos[a:a + 7]), camera)
                images[j, k] = image
                if ended and not held:
                    text = f"{d} {REASON_WORDS.get(reason, reason)} {cm:.1f} cm, {t:.2f} s"
                else:
                    text = f"{d} {times[j]:.2f} s, moved {cm:.1f} cm" + (" held" if ended and held else "")
                tiles[j][k] = label_tile(image, text=text, colour=colour)
    finally:
        painter.close()
    run_held = np.array([str(row[f"held_{d}"]).strip() == "1" for d in DIRECTION_NAMES])
    title = f"{method} on {code}, grasp {grasp}: run says {label}"
    strip = sheet_of([t for row_ in tiles for t in row_], columns=len(DIRECTION_NAMES), title=title)
    gif = [sheet_of(row_, columns=3, title=f"{title}; t = {t:.2f} s") for row_, t in zip(tiles, times)]
    return Rollout(strip=strip, frames=gif, held=np.asarray(result["held"], bool),
                   reason=np.asarray(result["reason"], object), run_held=run_held, name=f"{method}_{code}_{grasp}", images=images)


def _pose(q: np.ndarray) -> np.ndarray:
    """Free-joint ``qpos (7,)`` (pos, wxyz quat) -> ``T (4, 4)``."""
    import mujoco

    T = np.eye(4)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q[3:7], float))
    T[:3, :3], T[:3, 3] = R.reshape(3, 3), q[:3]
    return T
