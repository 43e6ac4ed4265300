"""Record an episode for the Rerun viewer (the ``replay`` extra: ``pip install 'semnav[replay]'``).

``semnav run scenario3 --record episode.rrd`` writes the recording, ``rerun episode.rrd`` opens
it. The recorder consumes what the rollout hands out per step (the world view and the policy's
telemetry, :func:`semnav_bench.rollout.run_episode`'s ``on_reset`` / ``on_step``); it does not
reach into the controller.

Everything is logged on one timeline, ``step`` (the control step), in the map's coordinates
(metres) as 3D entities at z = 0 seen with Z up: Rerun's 2D views draw y downwards, which would
mirror the map. At step ``k`` the robots are at their state ``k`` and the MPC entities show the
decision taken from that state (the telemetry of step ``k + 1``'s ``predict``):

==========================  ===================================================================
entity                      what
==========================  ===================================================================
``map/areas``               area outlines (closed strips), labelled by area name
``map/interfaces``          interface lines, labelled
``map/walls``               walls; ``map/obstacles`` obstacles; ``map/virtual`` virtual
                            boundaries (logged again at a step where the map changed)
``map/goals``               goal poses of the scenario's routes
``robots/<agent>``          the robot (position, footprint radius, its colour of the PNGs);
                            ``robots/<agent>/heading`` an arrow along its heading
``mpc/predicted/<agent>``   the predicted horizon of the agent's last solve (``predicted``)
``mpc/sets``                the coordinating sets: a strip through the members of each set of
                            two or more robots, labelled by its set key
``mpc/stop_lines/<agent>``  for an agent told to yield at a junction or passage: the stop
                            line the arbiter gave it (``stop_lines``), on its entry interface or
                            behind it for a queue or a passage
``mpc/log``                 a text line per step: the sets, who yields, failed solves
``solve_time/max_ms``       scalars per step: max and sum (``sum_ms``) over the sets' solves,
                            ``solve_time/config_ms`` at steps that reconfigured
``sets/count``              scalar: number of coordinating sets
==========================  ===================================================================

Example:
    >>> import semnav_env
    >>> from controllers import SemanticMPC
    >>> from semnav_bench.rollout import run_episode
    >>> env = semnav_env.parallel_env("scenario1", max_cycles=3)
    >>> with EpisodeRecorder("/tmp/episode.rrd") as rec:  # doctest: +SKIP
    ...     record = run_episode(env, SemanticMPC(), seed=0, scenario="scenario1",
    ...                          configuration="dynamic", on_reset=rec.start, on_step=rec.step)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from semnav_env.api import SolveStatus, WorldView
from semnav_env.plot import AGENT_RGB
from semnav_env.semantics.model import BoundaryKind, WorldModel

#: The timeline every entity is logged on.
TIMELINE = "step"
EXTRA = "replay"  # pyproject's optional extra that brings rerun-sdk

_BOUNDARY_ENTITY = {
    BoundaryKind.WALL: "map/walls",
    BoundaryKind.OBSTACLE: "map/obstacles",
    BoundaryKind.VIRTUAL: "map/virtual",
}
_COLOURS = {
    "map/areas": (190, 190, 190),
    "map/interfaces": (44, 160, 44),
    "map/walls": (60, 60, 60),
    "map/obstacles": (140, 86, 75),
    "map/virtual": (214, 39, 40),
    "stop": (230, 20, 20),
    "set": (120, 120, 120),
}


def require_rerun() -> Any:
    """The ``rerun`` module, or an ImportError saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise ImportError(
            f"recording needs rerun-sdk (the {EXTRA!r} extra): pip install 'semnav[{EXTRA}]'"
        ) from None
    return rerun


def _z(points: Any) -> np.ndarray:
    """(n, 2) map points as (n, 3) at z = 0."""
    xy = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(len(xy))])


class EpisodeRecorder:
    """Writes one episode to an ``.rrd`` file; :meth:`start` and :meth:`step` are the rollout's
    ``on_reset`` and ``on_step`` callbacks. Close it (or use it as a context manager) to flush.

    Args:
        path: the ``.rrd`` file to write (its folder must exist).
        name: the recording's application id, shown in the viewer.
    """

    def __init__(self, path: str | Path, *, name: str = "semnav") -> None:
        self._rr = require_rerun()
        self.path = Path(path)
        self._rec = self._rr.RecordingStream(name)
        self._rec.save(str(self.path))
        self._view: WorldView | None = None
        self._agents: tuple[str, ...] = ()
        self._logged_map: dict[str, Any] = {}  # entity -> the geometry logged last
        self._shown: dict[str, set[str]] = {"predicted": set(), "stop_lines": set()}
        self._present: set[str] = set()  # robots drawn at the last logged step
        self._prev_states: dict[str, np.ndarray] = {}
        self._park = False
        self.steps_logged = 0

    # ------------------------------------------------------------------ rollout callbacks
    def start(self, view: WorldView) -> None:
        """After reset: the map, the goals and the robots at step 0."""
        rr = self._rr
        self._view = view
        self._agents = tuple(view.possible_agents)
        self._park = getattr(view.scenario, "finish", "leave") == "park"
        self._send_blueprint()
        self._rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._rec.set_time(TIMELINE, sequence=0)
        self._log_map(view.world)
        goals = [(r.agent, r.goal) for r in view.scenario.routes if r.goal is not None]
        if goals:
            self._rec.log(
                "map/goals",
                rr.Points3D(
                    _z([g.position for _a, g in goals]),
                    radii=[g.tolerance_m for _a, g in goals],
                    colors=[self._colour(a) for a, _g in goals],
                    labels=[f"goal {a}" for a, _g in goals],
                ),
            )
        self._log_robots(view)

    def step(self, step: int, telemetry: Mapping[str, Any]) -> None:
        """After env step ``step``: the decision taken at ``step - 1`` and the robots at
        ``step``."""
        if self._view is None:
            raise RuntimeError("EpisodeRecorder.step before start(view): pass on_reset=start")
        self._rec.set_time(TIMELINE, sequence=step - 1)
        self._log_decision(telemetry)
        self._rec.set_time(TIMELINE, sequence=step)
        self._log_map(self._view.world)  # only what changed (run-time edits, moving obstacles)
        self._log_robots(self._view)
        self.steps_logged = step

    def close(self) -> None:
        """Flush and close the file."""
        self._rec.flush()
        self._rec.disconnect()

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ entities
    def _colour(self, agent: str) -> tuple[int, int, int]:
        index = self._agents.index(agent) if agent in self._agents else 0
        return AGENT_RGB[index % len(AGENT_RGB)]

    def _log_map(self, world: WorldModel) -> None:
        rr = self._rr
        entities: dict[str, tuple[list[np.ndarray], list[str]]] = {
            "map/areas": (
                [_z([*a.polygon, a.polygon[0]]) for a in world.areas.values()],
                list(world.areas),
            ),
            "map/interfaces": (
                [_z(i.line) for i in world.interfaces.values()],
                list(world.interfaces),
            ),
        }
        for entity in _BOUNDARY_ENTITY.values():
            entities[entity] = ([], [])
        for b in world.boundaries.values():
            strip = [*b.vertices, b.vertices[0]] if b.closed else list(b.vertices)
            strips, labels = entities[_BOUNDARY_ENTITY[b.kind]]
            strips.append(_z(strip))
            labels.append(b.name)
        for entity, (strips, labels) in entities.items():
            key = (tuple(labels), tuple(s.tobytes() for s in strips))
            before = self._logged_map.get(entity)
            if before == key:
                continue
            self._logged_map[entity] = key
            if not strips:  # none of this kind (any more): nothing shown
                if before is not None and before[0]:
                    self._rec.log(entity, rr.Clear(recursive=False))
                continue
            self._rec.log(
                entity,
                rr.LineStrips3D(
                    strips,
                    radii=0.03 if entity != "map/areas" else 0.01,
                    colors=_COLOURS[entity],
                    labels=labels,
                    show_labels=entity == "map/areas",
                ),
            )

    def _log_robots(self, view: WorldView) -> None:
        rr = self._rr
        states = view.states()
        radius = float(view.robot.footprint_radius_m)
        for agent, s in states.items():
            x, y, theta = (float(v) for v in s[:3])
            colour = self._colour(agent)
            self._rec.log(
                f"robots/{agent}",
                rr.Points3D([[x, y, 0.0]], radii=radius, colors=colour, labels=agent),
            )
            self._rec.log(
                f"robots/{agent}/heading",
                rr.Arrows3D(
                    origins=[[x, y, 0.0]],
                    vectors=[[radius * 1.6 * np.cos(theta), radius * 1.6 * np.sin(theta), 0.0]],
                    colors=colour,
                ),
            )
        # A robot that left the world ("leave") is cleared; a parked one stays where it parked.
        # At the episode's end (none left: the last arrived, or max_cycles) the last frame stays.
        for agent in self._present - set(states):
            if not self._park and states:
                for entity in (f"robots/{agent}", f"robots/{agent}/heading"):
                    self._rec.log(entity, rr.Clear(recursive=False))
        if states:
            self._present = set(states)
        self._prev_states = {a: np.asarray(s, dtype=float) for a, s in states.items()}

    def _log_decision(self, tel: Mapping[str, Any]) -> None:
        rr = self._rr
        predicted = tel.get("predicted") or {}
        for agent, path in predicted.items():
            self._rec.log(
                f"mpc/predicted/{agent}",
                rr.LineStrips3D([_z(path)], radii=0.02, colors=self._colour(agent)),
            )
        self._clear_missing("predicted", set(predicted))

        sets: Sequence[Sequence[str]] = tel.get("sets") or ()
        strips, labels = [], []
        for members in sets:
            names = sorted(members)
            at = [self._prev_states[a][:2] for a in names if a in self._prev_states]
            if len(at) >= 2:
                strips.append(_z(at))
                labels.append("+".join(names))
        if strips:
            self._rec.log(
                "mpc/sets",
                rr.LineStrips3D(strips, radii=0.05, colors=_COLOURS["set"], labels=labels),
            )
        else:
            self._rec.log("mpc/sets", rr.Clear(recursive=False))
        self._rec.log("sets/count", rr.Scalars(float(len(sets))))

        lines = {
            a: np.asarray(line, dtype=float) for a, line in (tel.get("stop_lines") or {}).items()
        }
        yielding = sorted(lines)
        for agent, line in lines.items():
            self._rec.log(
                f"mpc/stop_lines/{agent}",
                rr.LineStrips3D(
                    [_z(line)], radii=0.06, colors=_COLOURS["stop"], labels=f"{agent} yields"
                ),
            )
        self._clear_missing("stop_lines", set(lines))

        solve = tel.get("solve_time_s") or {}
        if solve:
            self._rec.log("solve_time/max_ms", rr.Scalars(1000.0 * max(solve.values())))
            self._rec.log("solve_time/sum_ms", rr.Scalars(1000.0 * sum(solve.values())))
        if tel.get("config_time_s") is not None:
            self._rec.log("solve_time/config_ms", rr.Scalars(1000.0 * float(tel["config_time_s"])))

        failed = {
            k: str(v) for k, v in (tel.get("status") or {}).items() if SolveStatus.parse(v).failed
        }
        text = "sets: " + " | ".join("+".join(sorted(s)) for s in sets)
        if yielding:
            text += "; yielding: " + ", ".join(yielding)
        if failed:
            text += "; failed: " + ", ".join(f"{k} ({v})" for k, v in failed.items())
        self._rec.log("mpc/log", rr.TextLog(text, level="WARN" if failed else "INFO"))

    def _clear_missing(self, kind: str, now: set[str]) -> None:
        for agent in self._shown[kind] - now:
            self._rec.log(f"mpc/{kind}/{agent}", self._rr.Clear(recursive=False))
        self._shown[kind] = now

    def _send_blueprint(self) -> None:
        """The viewer's layout: the map from above beside the solve times and the step log."""
        import rerun.blueprint as rrb

        (x0, y0, x1, y1) = self._view.world.bounds()
        cx, cy, span = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0)
        top = rrb.EyeControls3D(
            position=(cx, cy - 0.05 * span, 1.2 * span), look_target=(cx, cy, 0.0), eye_up=(0, 0, 1)
        )
        self._rec.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(
                    rrb.Spatial3DView(
                        name="map",
                        origin="/",
                        contents=["/map/**", "/robots/**", "/mpc/**"],
                        eye_controls=top,
                    ),
                    rrb.Vertical(
                        rrb.TimeSeriesView(name="solve time [ms]", origin="/solve_time"),
                        rrb.TimeSeriesView(name="coordinating sets", origin="/sets"),
                        rrb.TextLogView(name="sets, yielding, failures", origin="/mpc/log"),
                    ),
                    column_shares=[3, 2],
                )
            )
        )
