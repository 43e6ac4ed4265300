"""The pymunk world built from the world model: static boundaries, unicycle agents, contacts.

A package, one module per job: :mod:`.world` (the pymunk space: shapes, agents, moving
obstacles, stepping, contacts), :mod:`.unicycle` (the closed-form robot motion),
:mod:`.rays` (ray casting and distances to segments), :mod:`.chipmunk` (every call into pymunk's
private C layer: a pymunk upgrade touches that file only) and :mod:`.compiled` (the numba
settings the kernels share).

Method:

* Walls and obstacles are static pymunk segments along each boundary's outline (a polygon ring
  or a polyline), so non-convex shapes need no decomposition. Virtual boundaries and interfaces
  are not physical: they are constraints for the controllers and events for the env.
* Agents are dynamic circles (radius ``RobotParams.footprint_radius_m``, infinite moment, zero
  friction and elasticity, zero gravity). Their unicycle state ``(x, y, theta, v)`` is integrated
  in closed form (:func:`unicycle_rollout`) over the control period with the action held
  constant; each substep the body's velocity is set to the closed-form displacement of that
  substep divided by the substep, so in free space the pymunk trajectory *is* the closed-form one.
* Contacts: after every substep in which some pair touches (``begin``/``separate`` handlers keep
  the count, so free space costs nothing), one batch call appends all arbiters to a buffer; at the
  end of the control step each touching pair's deepest contact point over the substeps (pymunk's
  ``distance``, negative = penetration) becomes a :class:`Contact`. Collisions between control
  steps are therefore counted. After a substep with contacts, the part of the motion the contact
  solver removed (``(v_solved - v_commanded) * dt``) is taken back from the position: pymunk
  integrates positions before it solves contacts, and without this correction a robot driving
  into a wall would sink in by one substep's travel every substep.
* Speed: the per-step numeric work is compiled with numba (cached on disk; no fastmath, so the
  same IEEE operations as plain Python and the same numbers, bit for bit): the closed-form
  substep velocities, ray casting, the observation rows, and the whole substep loop, which
  calls chipmunk's C functions by address (:func:`_c_call`): ``cpSpaceStep`` and
  ``pymunk.batch``'s per-body record functions, which set or read a body's velocity and
  position through a buffer. So a substep costs no Python work, and static bodies are never
  visited. Ray casting tests each agent only against its grid cell's candidate segments
  (:class:`_StaticGrid`), which gives the same numbers as casting against every segment.
  Agents get fresh bodies at each reset, so no chipmunk state (bias velocity, cached contacts)
  leaks from one episode into the next.
* Moving obstacles (issue 7) are *kinematic* bodies (:meth:`PhysicsWorld.add_kinematic`): their
  outline is a set of segments in the body frame; the owner gives each control step's path
  (positions at the substep boundaries, :meth:`PhysicsWorld.set_kinematic_path`) and every
  substep the body's velocity is that substep's displacement over ``dt``, so it follows the path
  exactly, pushes agents it runs into (infinite mass) and its contacts are recorded as kind
  ``"obstacle"``. Their segments stay out of the static grid (rebuilding it every step would
  cost more than the step); ray casts test them separately.
* The unicycle speed ``v`` is the robot's wheel-speed state: contacts stop the body but do not
  change ``v`` (a robot pushing a wall keeps commanding its speed), and the heading follows the
  commanded ``omega`` regardless of contacts.

Example:
    >>> import numpy as np
    >>> from semnav_env.physics import unicycle_rollout
    >>> p, th, v = unicycle_rollout(np.zeros((1, 4)), np.array([[0.5, 0.0]]),
    ...                             np.array([0.0, 1.0]), 0.0, np.array([1.0]))
    >>> round(float(p[0, -1, 0]), 6), round(float(v[0, -1]), 6)
    (0.25, 0.5)
"""

from semnav_env.physics.rays import boundary_segments, point_segment_distance, ray_cast
from semnav_env.physics.unicycle import unicycle_rollout, unicycle_step
from semnav_env.physics.world import CT_AGENT, CT_OBSTACLE, CT_WALL, Contact, PhysicsWorld

__all__ = [
    "CT_AGENT",
    "CT_OBSTACLE",
    "CT_WALL",
    "Contact",
    "PhysicsWorld",
    "boundary_segments",
    "point_segment_distance",
    "ray_cast",
    "unicycle_rollout",
    "unicycle_step",
]
