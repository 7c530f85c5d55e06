#!/usr/bin/python3
"""The placement augmentation (pointpolicy/augment.py) on the shipped bread-on-plate and
bottle-upright datasets: a copy is still a demo of the task at its new places. Run by
services/policy/tests/training_augment.rs; alone: `/usr/bin/python3 training/test_augment.py`.
"""

import os
import sys
import unittest

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from pointpolicy import augment  # noqa: E402
from pointpolicy.data import Dataset, demo_points  # noqa: E402

DATASET = os.path.join(HERE, "..", "datasets", "bread_on_plate.npz")
WORKSPACE = augment.Workspace.parse("0.38,0.66,-0.28,-0.06", "0.40,0.68,0.06,0.24", 0.3)
BOTTLE = os.path.join(HERE, "..", "datasets", "bottle_upright.npz")
BOTTLE_WORKSPACE = augment.Workspace.parse("0.38,0.68,-0.22,0.17", None, 0.4)


def distances(points):
    """(L, N, N) pairwise distances of each frame's points."""
    return np.linalg.norm(points[:, :, None] - points[:, None], axis=-1)


def hand_stays_over_the_body(test, demo, copies, body, min_descent):
    """Wherever the demo's hand is over its body before the grasp (within 2 cm; more than
    `min_descent` frames), the copy's is over the moved body (within 2.5 cm): it goes there
    first, then down."""
    robot, objects, gripper = demo
    grasp, _ = augment.grasp_and_release(gripper)
    over = lambda r, o, t: np.linalg.norm(r[t].mean(axis=0)[:2] - o[t, body, :2].mean(axis=0))
    descent = [t for t in range(grasp) if over(robot, objects, t) < 0.02]
    test.assertGreater(len(descent), min_descent)
    for r, o in copies:
        for t in descent:
            test.assertLess(over(r, o, t), 0.025, f"frame {t}")


class PlacedCopies(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.data = Dataset(DATASET)
        cls.grasped, cls.target = cls.data.meta["groups"]
        cls.demo = demo_points(cls.data, 0)
        cls.copies = augment.copies(*cls.demo, cls.grasped, cls.target, WORKSPACE, 8, np.random.default_rng(7))

    def test_every_copy_is_made(self):
        self.assertEqual(len(self.copies), 8)

    def test_the_hand_and_the_bodies_stay_rigid(self):
        robot, objects, _ = self.demo
        for r, o in self.copies:
            self.assertLess(np.abs(distances(r) - distances(robot)).max(), 1e-9)
            for body in (self.grasped, self.target):
                self.assertLess(np.abs(distances(o[:, body]) - distances(objects[:, body])).max(), 1e-9)

    def test_the_robot_starts_where_it_always_starts(self):
        robot = self.demo[0]
        for r, _ in self.copies:
            self.assertLess(np.abs(r[0] - robot[0]).max(), 1e-12)

    def test_the_bodies_start_inside_the_workspace(self):
        for _, o in self.copies:
            g = o[0, self.grasped, :2].mean(axis=0)
            t = o[0, self.target, :2].mean(axis=0)
            x0, x1, y0, y1 = WORKSPACE.grasped_box
            self.assertTrue(x0 - 1e-9 <= g[0] <= x1 + 1e-9 and y0 - 1e-9 <= g[1] <= y1 + 1e-9, g)
            x0, x1, y0, y1 = WORKSPACE.target_box
            self.assertTrue(x0 - 1e-9 <= t[0] <= x1 + 1e-9 and y0 - 1e-9 <= t[1] <= y1 + 1e-9, t)

    def test_the_hand_grasps_the_moved_body_where_the_demo_grasped_it(self):
        robot, objects, gripper = self.demo
        grasp, release = augment.grasp_and_release(gripper)
        before = robot[grasp] - objects[grasp, self.grasped].mean(axis=0)
        for r, o in self.copies:
            after = r[grasp] - o[grasp, self.grasped].mean(axis=0)
            # The same grasp in the body's frame: the hand's offsets from the body's centre
            # are the demo's turned with the body, so their lengths are the demo's.
            np.testing.assert_allclose(np.linalg.norm(after, axis=1), np.linalg.norm(before, axis=1), atol=1e-9)
            # The body leaves the table with the hand and lands where the demo put it on the
            # moved target.
            held = o[grasp:release, self.grasped].mean(axis=1) - r[grasp:release].mean(axis=1)
            np.testing.assert_allclose(np.linalg.norm(held, axis=1),
                                       np.linalg.norm(objects[grasp:release, self.grasped].mean(axis=1)
                                                      - robot[grasp:release].mean(axis=1), axis=1), atol=1e-9)
            on_target = o[-1, self.grasped].mean(axis=0) - o[-1, self.target].mean(axis=0)
            demo_on_target = objects[-1, self.grasped].mean(axis=0) - objects[-1, self.target].mean(axis=0)
            np.testing.assert_allclose(on_target, demo_on_target, atol=1e-9)

    def test_the_hand_is_over_the_moved_body_when_the_demos_was_over_its_own(self):
        # A blend over time had the copy's hand arrive only as the gripper closed.
        hand_stays_over_the_body(self, self.demo, self.copies, self.grasped, min_descent=5)

    def test_the_hand_moves_no_faster_than_its_share_of_the_move(self):
        # A copy's step is the demo's plus its share of the shift: at most 5 cm a frame more
        # than the demo's, so a copy never teaches a jump.
        robot = self.demo[0]
        demo_steps = np.linalg.norm(np.diff(robot.mean(axis=1), axis=0), axis=1)
        for r, _ in self.copies:
            steps = np.linalg.norm(np.diff(r.mean(axis=1), axis=0), axis=1)
            self.assertLess((steps - demo_steps).max(), 0.05)

    def test_a_demo_without_a_grasp_is_left_out(self):
        robot, objects, gripper = self.demo
        self.assertEqual(augment.copies(robot, objects, -np.ones_like(gripper), self.grasped, self.target,
                                        WORKSPACE, 3, np.random.default_rng(0)), [])

    def test_a_malformed_workspace_names_its_argument(self):
        with self.assertRaisesRegex(ValueError, "--augment-target-box"):
            augment.Workspace.parse("0.38,0.66,-0.28,-0.06", "0.40,0.30,0.06,0.24", 0.3)
        with self.assertRaisesRegex(ValueError, "--augment-grasped-box"):
            augment.Workspace.parse("0.38,0.66", "0.40,0.68,0.06,0.24", 0.3)


class CopiesInPlace(unittest.TestCase):
    """One body taken up and put down where it was (the bottle stood up)."""

    @classmethod
    def setUpClass(cls):
        cls.data = Dataset(BOTTLE)
        (cls.body,) = cls.data.meta["groups"]
        cls.demo = demo_points(cls.data, 0)
        cls.copies = augment.copies(*cls.demo, cls.body, None, BOTTLE_WORKSPACE, 8, np.random.default_rng(3))

    def test_a_copy_starts_at_the_start_is_rigid_and_inside_the_workspace(self):
        robot, objects, _ = self.demo
        self.assertEqual(len(self.copies), 8)
        x0, x1, y0, y1 = BOTTLE_WORKSPACE.grasped_box
        for r, o in self.copies:
            self.assertLess(np.abs(r[0] - robot[0]).max(), 1e-12)
            self.assertLess(np.abs(distances(r) - distances(robot)).max(), 1e-9)
            self.assertLess(np.abs(distances(o[:, self.body]) - distances(objects[:, self.body])).max(), 1e-9)
            c = o[0, self.body, :2].mean(axis=0)
            self.assertTrue(x0 - 1e-9 <= c[0] <= x1 + 1e-9 and y0 - 1e-9 <= c[1] <= y1 + 1e-9, c)

    def test_from_the_grasp_on_the_hand_holds_the_body_as_the_demo_did_and_stands_it_up_moved(self):
        robot, objects, gripper = self.demo
        grasp, _ = augment.grasp_and_release(gripper)
        demo = objects[:, self.body][grasp:, :, None] - robot[grasp:, None]
        for r, o in self.copies:
            copy = o[:, self.body][grasp:, :, None] - r[grasp:, None]
            # Every object point's distance to every hand point, every frame: the demo's.
            np.testing.assert_allclose(np.linalg.norm(copy, axis=-1), np.linalg.norm(demo, axis=-1), atol=1e-9)
            # Stood up as in the demo: the heights are the demo's, the place is moved.
            np.testing.assert_allclose(o[-1, self.body, 2], objects[-1, self.body, 2], atol=1e-12)
            moved = o[0, self.body, :2].mean(axis=0) - objects[0, self.body, :2].mean(axis=0)
            end = o[-1, self.body, :2].mean(axis=0) - objects[-1, self.body, :2].mean(axis=0)
            self.assertLess(abs(np.linalg.norm(end) - np.linalg.norm(moved)), 0.1, (moved, end))

    def test_the_hand_is_over_the_moved_body_when_the_demos_was_over_its_own(self):
        hand_stays_over_the_body(self, self.demo, self.copies, self.body, min_descent=3)


if __name__ == "__main__":
    unittest.main()
