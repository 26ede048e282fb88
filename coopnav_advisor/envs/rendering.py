"""Matplotlib rendering of CoopNav: agents, landmarks and each agent's visibility circle.

``Renderer.draw(core, env_index)`` returns an RGB array of one environment of a
:class:`~coopnav_advisor.envs.core.BatchedCoopNav`; :func:`save_animation` writes a list of
frames to a GIF (pillow) or MP4 (ffmpeg, when installed); :func:`record_episode` runs a policy
for one episode and saves it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from coopnav_advisor.envs.core import AGENT_RADIUS, LANDMARK_RADIUS

AGENT_COLORS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3"]


class Renderer:
    """Draws one environment of a batched core into a fixed-size matplotlib figure."""

    def __init__(self, visibility: float, size_px: int = 400, human: bool = False) -> None:
        # Off-screen frames use a bare Agg canvas: no pyplot, and the user's backend is untouched.
        self._plt = require_display() if human else None
        self.visibility = visibility
        self.human = human
        dpi = 100
        if human:
            plt = self._plt
            plt.ion()
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            from matplotlib.figure import Figure
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))

    def draw(self, core, env_index: int = 0, title: str | None = None) -> np.ndarray:
        from matplotlib.patches import Circle

        ax = self.ax
        ax.clear()
        agents = core.agent_pos[env_index]
        landmarks = core.landmark_pos[env_index]
        extent = max(1.5, float(np.abs(np.concatenate([agents, landmarks])).max()) + 0.3)
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_facecolor("#f7f7f7")
        for x, y in landmarks:
            ax.add_patch(Circle((x, y), LANDMARK_RADIUS, color="#333333", zorder=2))
        for i, (x, y) in enumerate(agents):
            color = AGENT_COLORS[i % len(AGENT_COLORS)]
            if not math.isinf(self.visibility):
                ax.add_patch(Circle((x, y), self.visibility, fill=False, ls="--", lw=1,
                                    ec=color, alpha=0.6, zorder=1))
            ax.add_patch(Circle((x, y), AGENT_RADIUS, color=color, alpha=0.85, zorder=3))
        label = title if title is not None else f"t = {core.t}"
        ax.text(0.02, 0.97, label, transform=ax.transAxes, va="top", fontsize=9)
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._plt.pause(0.001)
        return frame

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


NON_INTERACTIVE_BACKENDS = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


def require_display():
    """pyplot, if it can show windows; otherwise a clear error (render_mode="human" needs one)."""
    import matplotlib.pyplot as plt

    backend = plt.get_backend().lower()
    if backend in NON_INTERACTIVE_BACKENDS:
        raise RuntimeError(
            f"render_mode='human' needs a display, but matplotlib's backend is {backend!r} "
            "which cannot open windows (no display?); use render_mode='rgb_array' and save_animation()"
        )
    return plt


def save_animation(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write RGB frames to ``path``: ``.gif`` with pillow, ``.mp4`` with ffmpeg."""
    path = Path(path)
    if not frames:
        raise ValueError("frames is empty: nothing to write")
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"path must end in .gif or .mp4, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:],
                       duration=int(1000 / fps), loop=0)
        return path
    import matplotlib.animation as animation
    from matplotlib.figure import Figure

    if not animation.writers.is_available("ffmpeg"):
        raise RuntimeError("writing .mp4 needs ffmpeg on PATH (apt-get install ffmpeg); use .gif instead")
    height, width = np.asarray(frames[0]).shape[:2]
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.axis("off")
    image = ax.imshow(frames[0])
    writer = animation.FFMpegWriter(fps=fps)
    with writer.saving(fig, str(path), dpi=100):
        for frame in frames:
            image.set_data(frame)
            writer.grab_frame()
    return path


def record_episode(
    policy: Callable[[np.ndarray], np.ndarray] | None,
    path: str | Path,
    visibility: float = 1.6,
    seed: int = 0,
    fps: int = 10,
    **env_kwargs,
) -> tuple[Path, float]:
    """Run one episode and save it as an animation; returns the path and the episode return.

    ``policy`` maps observations ``(N, obs_dim)`` to actions ``(N, 5)``; ``None`` acts uniformly
    at random. The return is in the env's reward units summed over steps and agents.
    """
    flags = env_kwargs.pop("visibility_flags", False)
    path, (total,) = record_panels([("", policy, visibility, flags)], path, seed=seed, fps=fps,
                                   **env_kwargs)
    return path, total


def record_panels(
    panels: Sequence[tuple],
    path: str | Path,
    seed: int = 0,
    fps: int = 10,
    **env_kwargs,
) -> tuple[Path, list[float]]:
    """The same episode start played by several policies, drawn side by side (one panel each).

    ``panels`` holds ``(label, policy, visibility)`` or ``(label, policy, visibility,
    visibility_flags)``: each policy acts on observations of its own visibility, from the same
    initial state (the same reset seed), in its own copy of the world.
    Teacher and student side by side show the imitation gap. Returns the path and each panel's
    episode return.
    """
    from coopnav_advisor.envs.core import BatchedCoopNav

    if not panels:
        raise ValueError("panels is empty: give at least one (label, policy, visibility)")
    worlds = []
    for label, policy, visibility, *flags in panels:
        core = BatchedCoopNav(num_envs=1, visibility=visibility, seed=seed,
                              visibility_flags=bool(flags and flags[0]), **env_kwargs)
        obs, _ = core.reset(seed=seed)
        worlds.append({"label": label, "policy": policy, "core": core, "obs": obs, "total": 0.0,
                       "renderer": Renderer(visibility), "rng": np.random.default_rng(seed)})

    def caption(world: dict) -> str:
        prefix = f"{world['label']}   " if world["label"] else ""
        return f"{prefix}t = {world['core'].t}   return = {world['total']:.1f}"

    frames = [np.concatenate([w["renderer"].draw(w["core"], title=caption(w)) for w in worlds], axis=1)]
    done = False
    while not done:
        for world in worlds:
            core = world["core"]
            if world["policy"] is None:
                actions = world["rng"].uniform(0.0, 1.0, size=(1, core.N, 5))
            else:
                actions = np.asarray(world["policy"](world["obs"][0]), dtype=np.float64)[None]
            world["obs"], _, rewards, done_now, _ = core.step(actions)
            world["total"] += float(rewards.sum())
            done = bool(done_now[0])  # every world has the same episode length
        frames.append(np.concatenate([w["renderer"].draw(w["core"], title=caption(w)) for w in worlds],
                                     axis=1))
    return save_animation(frames, path, fps=fps), [w["total"] for w in worlds]


def visibility_arg(text: str) -> float:
    """argparse type for a ``--visibility`` flag: a positive number or inf (shared by the CLIs)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number or inf, got {text!r}") from None
    if math.isnan(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number or inf, got {text!r}")
    return value


def add_render_arguments(parser: argparse.ArgumentParser, visibility_default: float | None = 1.6) -> None:
    """The flags of an episode recording (shared with ``coopnav-render``'s policy version)."""
    from coopnav_advisor.envs.core import PHYSICS, REWARDS

    add = parser.add_argument
    shown = "the policy's own" if visibility_default is None else f"{visibility_default:g}"
    add("--visibility", type=visibility_arg, default=visibility_default,
        help=f"visibility radius: a positive number, or inf for full observation (default {shown})")
    add("--seed", type=int, default=0,
        help="seed of the episode and of the random actions (default 0)")
    add("--out", type=Path, default=Path("episode.gif"),
        help="output file, .gif (pillow) or .mp4 (needs ffmpeg) (default episode.gif)")
    add("--physics", choices=PHYSICS, default="mpe",
        help="integration order: the original MPE's (default) or mpe2's")
    add("--reward", choices=REWARDS, default="paper", help="reward definition (default paper)")
    add("--N", type=int, default=3, help="agents and landmarks (default 3)")
    add("--max-cycles", type=int, default=25, help="episode length in steps (default 25)")
    add("--fps", type=int, default=10, help="frames per second (default 10)")


def check_render_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Clear errors for an output the writers cannot produce."""
    suffix = args.out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        parser.error(f"--out must end in .gif or .mp4, got {str(args.out)!r}")
    if suffix == ".mp4":
        import matplotlib.animation as animation

        if not animation.writers.is_available("ffmpeg"):
            parser.error("--out .mp4 needs ffmpeg on PATH (e.g. apt-get install ffmpeg); use a .gif")
    if args.fps < 1:
        parser.error(f"--fps must be a positive integer, got {args.fps}")


def main(argv: Sequence[str] | None = None) -> int:
    """Random agents only: one CoopNav episode written as GIF/MP4 (``coopnav-render`` without a
    policy does the same; this entry point stays for code that calls it)."""
    parser = argparse.ArgumentParser(
        prog="coopnav-render",
        description="Render one episode of limited-visibility CoopNav (agents act uniformly at "
        "random) to a GIF or MP4, with each agent's visibility circle, and print its return.",
    )
    add_render_arguments(parser)
    args = parser.parse_args(argv)
    check_render_arguments(parser, args)
    try:
        path, episode_return = record_episode(
            None, args.out, visibility=args.visibility, seed=args.seed, fps=args.fps,
            N=args.N, physics=args.physics, reward=args.reward, max_cycles=args.max_cycles,
        )
    except ValueError as error:  # a bad --N or --max-cycles, named by the env's own message
        parser.error(str(error))
    print(f"wrote {path} ({args.max_cycles + 1} frames, N={args.N}, visibility={args.visibility:g}, "
          f"physics={args.physics}, seed={args.seed})")
    print(f"episode return (random policy, reward={args.reward}, summed over {args.max_cycles} steps "
          f"and {args.N} agents): {episode_return:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
