"""Pick-and-place demos carried to other places (docs/learning.md, "Placement augmentation").

A policy trained on demos whose objects start in one square does not carry the grasp outside
it (bread on plate: 7 % from held-out positions). Points make the remedy cheap: a demo is
moved in space by moving its points, no image is rendered. One copy of a demo draws a new
place and yaw for the grasped body and a new place for the target body, and its trajectory is
warped so that it is still a demo of the task there:

- before the grasp (the gripper's first close) the grasped body stands moved rigidly (a yaw
  about its centre, then a shift), and the hand's points follow a blend from the demo's own
  (at the start: the robot starts where it always starts) to that motion (at the grasp);
- between the grasp and the release (the gripper's next open) the hand and the held body
  move together: their motion blends from the grasped body's to the target's shift, the yaw
  turned back about the hand's centre as it goes;
- from the release on, the hand and both bodies are shifted with the target.

A task of one body that is taken up and put down again where it was (a bottle stood up) has
no target: a copy moves the whole demo with the body from the grasp on ([`warp_in_place`]),
the hand's approach blended as above.

Heights are untouched (the table is flat). Each blend follows the demo's own horizontal
progress towards where it is going (the hand to the grasped body, the held body to the
target), not the clock: a human hand is over the loaf long before it closes (it goes there,
then down), and a blend over time would leave the copy's hand beside the loaf for the whole
descent and arrive only as it closes; the closed-loop arm, over the loaf and still high,
then closed there (docs/learning.md). A demo without a close and a later open is left as it
is.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class Workspace:
    """Where copies may put the bodies: boxes for the centres (x0, x1, y0, y1, metres) and
    the largest yaw change of the grasped body (radians, either way)."""

    grasped_box: tuple
    target_box: tuple  # None for a task of one body
    yaw: float

    @staticmethod
    def parse(grasped, target, yaw):
        """`target` None: a task of one body."""
        def box(text, name):
            try:
                values = tuple(float(v) for v in text.split(","))
            except ValueError:
                values = ()
            if len(values) != 4 or values[0] >= values[1] or values[2] >= values[3]:
                raise ValueError(f"{name}: expected x0,x1,y0,y1 with x0 < x1 and y0 < y1, got {text!r}")
            return values

        if not 0.0 <= yaw <= np.pi:
            raise ValueError(f"--augment-yaw: expected 0 to pi, got {yaw}")
        target_box = None if target is None else box(target, "--augment-target-box")
        return Workspace(box(grasped, "--augment-grasped-box"), target_box, yaw)


# Within this of its goal (horizontally) a way is covered: a hand over the loaf is there.
ARRIVED_M = 0.02


def progress(moving, goal):
    """How far along its way to `goal` (xy) each frame of `moving` (L, 2) is: 0 at its first
    frame, 1 from the first frame within ARRIVED_M of the goal (or at its last frame, if it
    never comes that close), never going back (a running maximum)."""
    left = np.linalg.norm(moving - goal, axis=1)
    if left[0] <= ARRIVED_M:
        return np.ones(len(left))
    covered = np.maximum.accumulate(np.clip((left[0] - left) / (left[0] - ARRIVED_M), 0.0, 1.0))
    if covered[-1] <= 0.0:
        return np.linspace(0.0, 1.0, len(left))
    return covered / covered[-1]


def yaw_matrix(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def grasp_and_release(gripper):
    """Frame indices of the gripper's first close and its next open, or None."""
    closed = gripper > 0.0
    closes = np.nonzero(~closed[:-1] & closed[1:])[0]
    if len(closes) == 0:
        return None
    grasp = closes[0] + 1
    opens = np.nonzero(closed[grasp:-1] & ~closed[grasp + 1:])[0]
    if len(opens) == 0:
        return None
    return grasp, grasp + opens[0] + 1


def warp(robot, objects, gripper, grasped, target, shift_grasped, yaw, shift_target):
    """One demo moved: `robot` (L, 9, 3) and `objects` (L, P, 3) in metres, `gripper` (L,),
    `grasped` and `target` the object-point indices of the two bodies, the grasped body's
    shift (xy) and yaw, the target's shift (xy). Returns new (robot, objects), or None when
    the demo has no grasp and release."""
    events = grasp_and_release(gripper)
    if events is None:
        return None
    grasp, release = events
    length = robot.shape[0]
    d_g = np.array([shift_grasped[0], shift_grasped[1], 0.0])
    d_t = np.array([shift_target[0], shift_target[1], 0.0])
    pivot = objects[0, grasped].mean(axis=0)  # the grasped body's centre as it stands
    pivot[2] = 0.0
    hand_at_grasp = robot[grasp].mean(axis=0)
    # The shift that keeps the hand's motion continuous at the grasp when the yaw's pivot
    # moves from the body's centre to the hand's.
    rot = yaw_matrix(yaw)
    k = rot @ (hand_at_grasp - pivot) + pivot - hand_at_grasp
    k[2] = 0.0

    out_robot = robot.copy()
    out_objects = objects.copy()
    out_objects[:, target] += d_t
    still = rot @ (objects[:, grasped] - pivot)[..., None]
    # The hand's way to the grasped body, then the held body's way to the target.
    to_grasp = progress(robot[:grasp + 1].mean(axis=1)[:, :2], pivot[:2])
    to_target = progress(objects[grasp:release + 1, grasped].mean(axis=1)[:, :2],
                         objects[0, target, :2].mean(axis=0))
    for t in range(length):
        if t < grasp:
            w = to_grasp[t]
            r = yaw_matrix(w * yaw)
            out_robot[t] = (r @ (robot[t] - pivot).T).T + pivot + w * d_g
            out_objects[t, grasped] = still[t, :, :, 0] + pivot + d_g
        else:
            w = to_target[min(t, release) - grasp]
            r = yaw_matrix((1.0 - w) * yaw)
            centre = robot[t].mean(axis=0)
            shift = (1.0 - w) * (d_g + k) + w * d_t
            out_robot[t] = (r @ (robot[t] - centre).T).T + centre + shift
            out_objects[t, grasped] = (r @ (objects[t, grasped] - centre).T).T + centre + shift
    return out_robot, out_objects


def warp_in_place(robot, objects, gripper, body, shift, yaw):
    """One demo of a single body moved: before the grasp the body stands turned by `yaw` about
    its centre and shifted by `shift` (xy), and the hand blends from its own way (the start)
    to that motion by its progress towards the body; from the grasp on the hand and the body
    both undergo it, so the body is put down where the demo put it, moved. Returns new
    (robot, objects), or None when the demo has no grasp and release."""
    events = grasp_and_release(gripper)
    if events is None:
        return None
    grasp, _ = events
    d = np.array([shift[0], shift[1], 0.0])
    pivot = objects[0, body].mean(axis=0)
    pivot[2] = 0.0
    out_robot = robot.copy()
    out_objects = objects.copy()
    rot = yaw_matrix(yaw)
    out_objects[:, body] = np.einsum("ij,lpj->lpi", rot, objects[:, body] - pivot) + pivot + d
    to_grasp = progress(robot[:grasp + 1].mean(axis=1)[:, :2], pivot[:2])
    for t in range(robot.shape[0]):
        w = to_grasp[t] if t < grasp else 1.0
        out_robot[t] = (yaw_matrix(w * yaw) @ (robot[t] - pivot).T).T + pivot + w * d
    return out_robot, out_objects


def copies(robot, objects, gripper, grasped, target, workspace, count, rng):
    """`count` warped copies of one demo, each to a place drawn uniformly in the workspace
    (`target` None: a task of one body, put down where it was taken up)."""
    if target is None:
        centre = objects[0, grasped, :2].mean(axis=0)
        x0, x1, y0, y1 = workspace.grasped_box
        out = []
        for _ in range(count):
            to = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            moved = warp_in_place(robot, objects, gripper, grasped, to - centre,
                                  rng.uniform(-workspace.yaw, workspace.yaw))
            if moved is None:
                break
            out.append(moved)
        return out
    centre_g = objects[0, grasped, :2].mean(axis=0)
    centre_t = objects[0, target, :2].mean(axis=0)
    out = []
    for _ in range(count):
        gx0, gx1, gy0, gy1 = workspace.grasped_box
        tx0, tx1, ty0, ty1 = workspace.target_box
        to_g = np.array([rng.uniform(gx0, gx1), rng.uniform(gy0, gy1)])
        to_t = np.array([rng.uniform(tx0, tx1), rng.uniform(ty0, ty1)])
        yaw = rng.uniform(-workspace.yaw, workspace.yaw)
        moved = warp(robot, objects, gripper, grasped, target, to_g - centre_g, yaw, to_t - centre_t)
        if moved is None:
            break
        out.append(moved)
    return out
