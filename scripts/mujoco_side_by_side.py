#!/usr/bin/env python3
"""Side-by-side check of CDE-rs's wrist camera against MuJoCo.

For frames along each scripted solve, exported by cde-envs' `export_solve` example (joint angles,
finger openings, task-object joint, our camera pose, our 84x84 RGB and object ids), this sets the
same configuration in Gymnasium-Robotics' FrankaKitchen-v1 (1.4.2) or robosuite's Lift (1.5.2,
Panda), runs mj_forward, renders the wrist camera at 84x84 with RGB and MuJoCo's segmentation, and
compares the concept object's mask with ours.

Usage (from the workspace root, with a Python that has mujoco, gymnasium-robotics 1.4.2 and robosuite 1.5.2):

    export CARGO_TARGET_DIR=$HOME/.cache/cde-rs/target-vis
    cargo run --release -p cde-envs --example export_solve -- --task all --out target/mujoco_check
    MUJOCO_GL=egl ~/.venv-peers/bin/python scripts/mujoco_side_by_side.py \
        --export target/mujoco_check --out docs
    # one task: --tasks microwave; MUJOCO_GL=osmesa where EGL is missing

Writes `docs/img/mujoco_vs_cde_{task}.png` (per frame, MuJoCo above, CDE-rs below, the concept
mask tinted green; a third row shows both masks: yellow = both, red = MuJoCo only, blue = ours
only; a fourth row the same with MuJoCo's near clip plane moved to ours), `docs/mujoco_check.csv`
(one row per frame) and the tables in `docs/mujoco_check.md` (between its generated-block markers;
the prose around them is kept).

Columns: `iou` compares MuJoCo as the reference renders it (near plane `vis.map.znear *
stat.extent`: 6.7 cm in the kitchen, 1.1 cm in Lift) with ours (near 1 cm); `iou_near` renders
MuJoCo with our near plane; `iou_near_unoccluded` counts only pixels where neither render shows
the robot (the hand and fingers are meshes in MuJoCo, primitives in cde-envs). Frames where the
concept mask has fewer than 20 px in both renders are left blank.

The kitchen XML has no wrist camera. The script mounts PSL's / robosuite's `eye_in_hand` on the
kitchen arm by editing the loaded model spec (mujoco.MjSpec): a body `right_hand` on
`panda0_link7` at (0, 0, 0.1065), quat (0.924, 0, 0, -0.383), holding the camera at (0.05, 0, 0),
quat (0, 0.707108, 0.707108, 0), fovy 75 (PSL's d4rl fork, `chain0.xml`; the same lines as robosuite's Panda).
Lift uses robosuite's own `robot0_eye_in_hand`.

Frame correspondence: the same joint angles. cde-envs reports the arm in the standard Panda
convention; the kitchen chain's joint-6 zero is pi/2 off and its link 7 is turned pi/4, so
q6_kitchen = q6 - pi/2 and q7_kitchen = q7 - pi/4 (the inverse of cde-envs'
`kitchen_init_q_standard`). Both camera poses are recorded per frame (position distance in mm,
angle between optical axes and between image-right axes in degrees), so a mount or kinematics
mismatch shows as a number, not as a guess from the pictures.
"""
import argparse
import csv
import json
import math
import os
import sys
import warnings

warnings.filterwarnings("ignore")
gl = os.environ.get("MUJOCO_GL")
if gl in ("egl", "osmesa") and "PYOPENGL_PLATFORM" not in os.environ:
    os.environ["PYOPENGL_PLATFORM"] = gl

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

KITCHEN_TASKS = ("microwave", "knob", "switch", "cabinet")
TASKS = KITCHEN_TASKS + ("lift",)
SIZE = 84
MIN_PIXELS = 20  # the visibility threshold: IoU only where either mask has >= 20 px
IOU_GOAL = 0.8

# cde-envs' object ids (cde_envs::object_ids), for naming pixels in the report.
CDE_ROBOT = 1

# qpos addresses of the kitchen model (Gymnasium-Robotics kitchen XML; the same indices as D4RL).
KITCHEN_QPOS = {
    "microwave": [(22, 1.0)],
    # knob 4 (top burner) and its display slide, coupled knob = 174 * burner.
    "knob": [(15, 1.0), (16, 1.0 / 174.0)],
    # light switch and its display slide, switch = 14 * light.
    "switch": [(17, 1.0), (18, 1.0 / 14.0)],
    "cabinet": [(19, 1.0)],
}


def die(msg):
    sys.exit(f"mujoco_side_by_side: {msg}")


# ---------------------------------------------------------------- models


def kitchen_model():
    """FrankaKitchen-v1's model with the eye-in-hand camera added, and the env's init_qpos."""
    import gymnasium as gym
    import gymnasium_robotics  # noqa: F401  (registers FrankaKitchen-v1)

    gym.register_envs(gymnasium_robotics)
    env = gym.make("FrankaKitchen-v1")
    robot = env.unwrapped.robot_env
    init_qpos = np.array(robot.init_qpos, dtype=np.float64).copy()
    spec = mujoco.MjSpec.from_file(robot.fullpath)
    link7 = spec.body("panda0_link7")
    if link7 is None:
        die(f"no body panda0_link7 in {robot.fullpath}")
    hand = link7.add_body(name="right_hand", pos=[0, 0, 0.1065], quat=[0.924, 0, 0, -0.383])
    hand.add_camera(name="eye_in_hand", pos=[0.05, 0, 0], quat=[0, 0.707108, 0.707108, 0], fovy=75)
    model = spec.compile()
    ref = env.unwrapped.model
    if (model.nq, model.ngeom, model.nbody) != (ref.nq, ref.ngeom, ref.nbody + 1):
        die("the edited kitchen model differs from FrankaKitchen-v1's beyond the added camera body: "
            f"nq {model.nq}/{ref.nq}, ngeom {model.ngeom}/{ref.ngeom}, nbody {model.nbody}/{ref.nbody}+1")
    env.close()
    data = mujoco.MjData(model)
    return model, data, init_qpos


def geoms_of_bodies(model, bodies, group=None):
    ids = set()
    for name in bodies:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0:
            die(f"no body {name!r} in the model")
        for g in range(model.ngeom):
            if model.geom_bodyid[g] == b and (group is None or model.geom_group[g] == group):
                ids.add(g)
    return ids


def kitchen_concept_geoms(model, task):
    """MuJoCo geoms of each task's concept object, the counterpart of cde-envs' concept ids.

    Visual geoms only (group 1): those are what the camera draws. Microwave and cabinet: the
    handle (bar and standoffs), not the door, as cde-envs' masks; knob: the whole `knob 4` body
    (bar, disc and red marker); switch: lever and base plate, as cde-envs' LIGHT_SWITCH.
    """
    if task == "microwave":
        door = geoms_of_bodies(model, ["microdoorroot"], group=1)
        return {g for g in door if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE}
    if task == "knob":
        return geoms_of_bodies(model, ["knob 4"], group=1)
    if task == "switch":
        return geoms_of_bodies(model, ["lightswitchbaseroot", "lightswitchroot"], group=1)
    if task == "cabinet":
        link = geoms_of_bodies(model, ["slidelink"], group=1)
        return {g for g in link if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER}
    raise ValueError(task)


def kitchen_robot_geoms(model):
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)]
    bodies = [n for n in names if n.startswith("panda0_")]
    return geoms_of_bodies(model, bodies)


def set_kitchen_state(model, data, init_qpos, frame, task):
    q = np.array(frame["arm_q_rad_standard"], dtype=np.float64)
    q[5] -= math.pi / 2
    q[6] -= math.pi / 4
    qpos = init_qpos.copy()
    qpos[0:7] = q
    qpos[7:9] = frame["finger_opening_m"]
    # Objects the task does not move stay at 0, as in cde-envs (init_qpos has tiny settling values).
    qpos[9:23] = 0.0
    for adr, scale in KITCHEN_QPOS[task]:
        qpos[adr] = frame["object_q"] * scale
    data.qpos[:] = qpos
    data.qvel[:] = 0
    mujoco.mj_forward(model, data)


class Lift:
    """robosuite Lift with a Panda; the cube's size and pose are set per frame from the export."""

    def __init__(self):
        import robosuite

        self.env = robosuite.make(
            "Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=True,
            use_camera_obs=False, use_object_obs=True, camera_names="robot0_eye_in_hand",
            camera_heights=SIZE, camera_widths=SIZE, hard_reset=False, ignore_done=True)
        self.env.reset()
        self.model = self.env.sim.model._model
        self.data = self.env.sim.data._data
        robot = self.env.robots[0]
        self.arm_qpos = np.array(robot._ref_joint_pos_indexes)
        grip = robot._ref_gripper_joint_pos_indexes
        self.grip_qpos = np.array(grip["right"] if isinstance(grip, dict) else grip)
        cube_joint = self.env.cube.joints[0]
        self.cube_qpos = self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, cube_joint)]
        cube_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.env.cube.root_body)
        self.cube_geoms = {g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] == cube_body}
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(self.model.nbody)]
        self.robot_geoms = geoms_of_bodies(
            self.model, [n for n in names if n.startswith(("robot0_", "gripper0_"))])
        if len(self.arm_qpos) != 7 or len(self.grip_qpos) != 2:
            die(f"unexpected Panda joint layout: arm {self.arm_qpos}, gripper {self.grip_qpos}")

    def set_state(self, frame):
        m, d = self.model, self.data
        half = frame["object_half_size_m"]
        for g in self.cube_geoms:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                m.geom_size[g] = [half, half, half]
        d.qpos[self.arm_qpos] = frame["arm_q_rad_standard"]
        o = frame["finger_opening_m"]
        d.qpos[self.grip_qpos] = [o[0], -o[1]]  # robosuite: finger 1 in 0..0.04, finger 2 in -0.04..0
        x, y, z, w = frame["object_rotation_xyzw"]
        d.qpos[self.cube_qpos:self.cube_qpos + 7] = list(frame["object_position_m"]) + [w, x, y, z]
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)


# ---------------------------------------------------------------- rendering and comparison


def scene_option(robosuite_groups):
    """What the reference cameras draw: no sites (robosuite hides its gripper sites; the kitchen's
    are in group 3), and for robosuite only the visual geoms (its offscreen context sets
    geomgroup[0] = 0, geomgroup[1] = 1; the kitchen draws its groups 0-2, visual meshes)."""
    opt = mujoco.MjvOption()
    opt.sitegroup[:] = 0
    if robosuite_groups:
        opt.geomgroup[:] = 0
        opt.geomgroup[1] = 1
    return opt


def render(model, data, camera, opt, near_m=None):
    """RGB and per-pixel geom id (-1: none). `near_m` overrides the model's near clip plane
    (MuJoCo's is `vis.map.znear * stat.extent`)."""
    znear = model.vis.map.znear
    if near_m is not None:
        model.vis.map.znear = near_m / model.stat.extent
    r = mujoco.Renderer(model, SIZE, SIZE)
    r.update_scene(data, camera=camera, scene_option=opt)
    rgb = r.render().copy()
    r.enable_segmentation_rendering()
    r.update_scene(data, camera=camera, scene_option=opt)
    seg = r.render().copy()
    r.close()
    model.vis.map.znear = znear
    geom = np.where(seg[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM, seg[:, :, 0], -1)
    return rgb, geom


def camera_pose(model, data, camera):
    c = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if c < 0:
        die(f"no camera {camera!r}")
    return data.cam_xpos[c].copy(), data.cam_xmat[c].reshape(3, 3).copy(), float(model.cam_fovy[c])


def angle_deg(a, b):
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(float(np.clip(a @ b, -1, 1))))


def iou(a, b):
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else float("nan")


def mean_abs_diff(a, b):
    """Mean absolute difference of two RGB images, in 8-bit levels over all channels."""
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def luma(rgb):
    """Mean luminance (Rec. 601), 8-bit levels."""
    return float((rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).mean())


def tint(rgb, mask):
    out = rgb.astype(np.float32)
    out[mask] = out[mask] * 0.45 + np.array([0, 255, 0]) * 0.55
    return out.astype(np.uint8)


def overlap_image(mj, ours):
    out = np.zeros((SIZE, SIZE, 3), np.uint8) + 40
    out[mj & ours] = (255, 220, 0)
    out[mj & ~ours] = (230, 40, 40)
    out[~mj & ours] = (60, 110, 255)
    return out


def filmstrip(rows, path, zoom=2, gap=2, labels=None):
    n = len(rows[0])
    w = SIZE * zoom
    label_h = 12 if labels else 0
    img = Image.new("RGB", (n * w + (n - 1) * gap, len(rows) * (w + gap) - gap + label_h), "white")
    for r, row in enumerate(rows):
        for i, tile in enumerate(row):
            im = Image.fromarray(tile).resize((w, w), Image.NEAREST)
            img.paste(im, (i * (w + gap), label_h + r * (w + gap)))
    if labels:
        draw = ImageDraw.Draw(img)
        for i, text in enumerate(labels):
            draw.text((i * (w + gap) + 2, 0), text, fill=(0, 0, 0))
    img.save(path)


def run_task(task, export_dir, img_dir, models):
    meta_path = os.path.join(export_dir, task, "frames.json")
    if not os.path.exists(meta_path):
        die(f"{meta_path} is missing: run the export_solve example first (see the usage above)")
    with open(meta_path) as f:
        meta = json.load(f)
    ours_concept = set(meta["concept_object_ids"][0])
    if task == "lift":
        if "lift" not in models:
            models["lift"] = Lift()
        lift = models["lift"]
        model, data, camera = lift.model, lift.data, "robot0_eye_in_hand"
        concept_geoms, robot_geoms = lift.cube_geoms, lift.robot_geoms
        opt = scene_option(robosuite_groups=True)
    else:
        if "kitchen" not in models:
            models["kitchen"] = kitchen_model()
        model, data, init_qpos = models["kitchen"]
        camera = "eye_in_hand"
        concept_geoms, robot_geoms = kitchen_concept_geoms(model, task), kitchen_robot_geoms(model)
        opt = scene_option(robosuite_groups=False)
    rows, top, bottom, masks, masks_near, labels, plain = [], [], [], [], [], [], []
    for fr in meta["frames"]:
        if task == "lift":
            lift.set_state(fr)
        else:
            set_kitchen_state(model, data, init_qpos, fr, task)
        rgb, geom = render(model, data, camera, opt)
        mj_mask = np.isin(geom, list(concept_geoms))
        mj_robot = np.isin(geom, list(robot_geoms))
        # The same with MuJoCo's near clip plane moved to ours: isolates geometry from clipping.
        rgb_near, geom_near = render(model, data, camera, opt, near_m=fr["camera"]["near_m"])
        mj_mask_near = np.isin(geom_near, list(concept_geoms))
        mj_robot_near = np.isin(geom_near, list(robot_geoms))
        ours_rgb = np.array(Image.open(os.path.join(export_dir, task, fr["rgb_png"])).convert("RGB"))
        ours_flat = np.array(Image.open(os.path.join(export_dir, task, fr["rgb_flat_png"])).convert("RGB"))
        ours_ids = np.array(Image.open(os.path.join(export_dir, task, fr["ids_png"])))
        ours_mask = np.isin(ours_ids, list(ours_concept))
        ours_robot = ours_ids == CDE_ROBOT
        pos, xmat, fovy = camera_pose(model, data, camera)
        cam = fr["camera"]
        n_mj, n_ours = int(mj_mask.sum()), int(ours_mask.sum())
        counted = max(n_mj, n_ours) >= MIN_PIXELS
        counted_near = max(int(mj_mask_near.sum()), n_ours) >= MIN_PIXELS
        # Pixels where neither render shows the robot: the object's own geometry, without the
        # hand's occlusion (our fingers and hand are collision primitives, MuJoCo's are meshes).
        free = ~(mj_robot_near | ours_robot)
        counted_free = max(int((mj_mask_near & free).sum()), int((ours_mask & free).sum())) >= MIN_PIXELS
        row = dict(
            task=task, frame=fr["index"], step=fr["step"], object_q=round(fr["object_q"], 4),
            mj_px=n_mj, cde_px=n_ours, iou=round(iou(mj_mask, ours_mask), 3) if counted else "",
            mj_near_px=int(mj_mask_near.sum()),
            iou_near=round(iou(mj_mask_near, ours_mask), 3) if counted_near else "",
            iou_near_unoccluded=(round(iou(mj_mask_near & free, ours_mask & free), 3)
                                 if counted_free else ""),
            rgb_mae=round(mean_abs_diff(rgb_near, ours_rgb), 1),
            rgb_mae_flat=round(mean_abs_diff(rgb_near, ours_flat), 1),
            luma_mj=round(luma(rgb_near), 1), luma_cde=round(luma(ours_rgb), 1),
            luma_cde_flat=round(luma(ours_flat), 1),
            robot_iou=round(iou(mj_robot, ours_robot), 3),
            robot_iou_near=round(iou(mj_robot_near, ours_robot), 3),
            mj_near_m=round(float(model.vis.map.znear * model.stat.extent), 4),
            cam_mj=" ".join(f"{v:.4f}" for v in pos),
            cam_cde=" ".join(f"{v:.4f}" for v in cam["position_m"]),
            cam_dist_mm=round(float(np.linalg.norm(pos - np.array(cam["position_m"]))) * 1000, 2),
            axis_deg=round(angle_deg(-xmat[:, 2], -np.array(cam["z_axis"])), 3),
            right_deg=round(angle_deg(xmat[:, 0], cam["x_axis"]), 3),
            fovy_mj=fovy, fovy_cde=cam["fovy_deg"])
        rows.append(row)
        top.append(tint(rgb, mj_mask))
        bottom.append(tint(ours_rgb, ours_mask))
        plain.extend([rgb_near, ours_rgb, ours_flat])
        masks.append(overlap_image(mj_mask, ours_mask))
        masks_near.append(overlap_image(mj_mask_near, ours_mask))
        labels.append(f"t={fr['step']} IoU {row['iou'] if counted else '-'}")
        print(json.dumps(row), flush=True)
    os.makedirs(img_dir, exist_ok=True)
    filmstrip([top, bottom, masks, masks_near], os.path.join(img_dir, f"mujoco_vs_cde_{task}.png"), labels=labels)
    # Untinted: MuJoCo with our near plane, ours textured (the default), ours flat.
    filmstrip([plain[0::3], plain[1::3], plain[2::3]], os.path.join(img_dir, f"mujoco_vs_cde_look_{task}.png"),
              labels=[f"t={r['step']} MAE {r['rgb_mae']} / flat {r['rgb_mae_flat']}" for r in rows])
    return meta, rows


def summarise(results):
    lines = []

    def stats(values):
        return (round(float(np.mean(values)), 3), round(float(np.min(values)), 3)) if values else ("", "")

    for task, (meta, rows) in results.items():
        ious = [r["iou"] for r in rows if r["iou"] != ""]
        near = stats([r["iou_near"] for r in rows if r["iou_near"] != ""])
        free = stats([r["iou_near_unoccluded"] for r in rows if r["iou_near_unoccluded"] != ""])
        dists = [r["cam_dist_mm"] for r in rows]
        axes = [r["axis_deg"] for r in rows]
        lines.append(dict(
            task=task, concept=meta["concept_names"][0], frames=len(rows), counted=len(ious),
            mean_iou=round(float(np.mean(ious)), 3) if ious else "",
            min_iou=round(float(np.min(ious)), 3) if ious else "",
            meets_goal=("yes" if ious and min(ious) >= IOU_GOAL else "no") if ious else "n/a",
            mean_iou_near=near[0], min_iou_near=near[1],
            meets_goal_near="yes" if near[1] != "" and near[1] >= IOU_GOAL else "no",
            mean_iou_near_unoccluded=free[0], min_iou_near_unoccluded=free[1],
            cam_dist_mm_max=round(max(dists), 2), axis_deg_max=round(max(axes), 3),
            robot_iou_mean=round(float(np.mean([r["robot_iou"] for r in rows])), 3),
            rgb_mae_mean=round(float(np.mean([r["rgb_mae"] for r in rows])), 1),
            rgb_mae_flat_mean=round(float(np.mean([r["rgb_mae_flat"] for r in rows])), 1),
            luma_mj_mean=round(float(np.mean([r["luma_mj"] for r in rows])), 1),
            luma_cde_mean=round(float(np.mean([r["luma_cde"] for r in rows])), 1),
            luma_cde_flat_mean=round(float(np.mean([r["luma_cde_flat"] for r in rows])), 1)))
    return lines


FRAME_COLUMNS = ["task", "frame", "step", "object_q", "mj_px", "cde_px", "iou", "mj_near_px", "iou_near",
                 "iou_near_unoccluded", "robot_iou", "robot_iou_near", "cam_dist_mm", "axis_deg",
                 "right_deg", "rgb_mae", "rgb_mae_flat", "luma_mj", "luma_cde", "luma_cde_flat"]


def table(rows, keys):
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--export", default="target/mujoco_check", help="export_solve's --out folder")
    ap.add_argument("--out", default="docs", help="where mujoco_check.{md,csv} and img/ go")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    a = ap.parse_args()
    models, results = {}, {}
    for task in a.tasks:
        results[task] = run_task(task, a.export, os.path.join(a.out, "img"), models)
    all_rows = [r for _, rows in results.values() for r in rows]
    with open(os.path.join(a.out, "mujoco_check.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(all_rows[0].keys()))
        w.writeheader()
        w.writerows(all_rows)
    summary = summarise(results)
    tables = ("### Summary\n\n" + table(summary, list(summary[0].keys()))
              + "\n\n### Per frame\n\n(camera positions in world frame: `docs/mujoco_check.csv`)\n\n"
              + table(all_rows, FRAME_COLUMNS) + "\n")
    write_tables(os.path.join(a.out, "mujoco_check.md"), tables)
    print(json.dumps(summary))


BEGIN, END = "<!-- tables: begin (written by scripts/mujoco_side_by_side.py) -->", "<!-- tables: end -->"


def write_tables(path, tables):
    """Replaces the generated block of `path` (between BEGIN and END), keeping the prose around it."""
    text = open(path).read() if os.path.exists(path) else "# Wrist camera against MuJoCo\n\n" + BEGIN + "\n" + END + "\n"
    if BEGIN not in text or END not in text:
        die(f"{path} lacks the markers {BEGIN!r} / {END!r}; add them where the tables belong")
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    with open(path, "w") as f:
        f.write(head + BEGIN + "\n" + tables + END + tail)


if __name__ == "__main__":
    main()
