"""Writers of tiny dataset trees in each publisher's **official** format (not uncle-bench's own):
KITTI depth completion + raw, Virtual KITTI 2, VOID, ScanNet ``.sens``, NYUv2 labeled ``.mat`` +
raw dumps, Waymo v2 parquet and v1 tfrecord. Each returns what it wrote (depths in metres, K,
frame colours) so tests compare what the adapters read with it. Sizes are parameters, so
``bench/data.py`` writes the same trees at realistic sizes.

Frame ``f`` of a sequence has the colour ``frame_colour(f)`` in its top-left 4x4 block, so a
test can tell which frame an adapter returned as prev / image / next.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
KITTI_K3 = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
VOID_K = np.array([[514.638, 0.0, 315.267], [0.0, 518.858, 247.358], [0.0, 0.0, 1.0]])


def frame_colour(f: int) -> tuple[int, int, int]:
    return ((37 * f + 11) % 256, (91 * f + 3) % 256, (13 * f + 200) % 256)


def frame_image(f: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """RGB uint8 with texture and the frame's colour in the top-left 4x4 block."""
    rng = np.random.default_rng(seed * 100003 + f)
    img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (3, 3), 0)
    img[:4, :4] = frame_colour(f)
    return img


def write_rgb(path: Path, rgb: np.ndarray, quality: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if quality else []
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)


def write_u16(path: Path, values: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.asarray(values, np.uint16))


def sparse_metres(shape, density, seed, lo=1.0, hi=80.0) -> np.ndarray:
    """Depth on a random ``density`` share of pixels, quantised to 1/256 m (exact in a PNG)."""
    rng = np.random.default_rng(seed)
    d = np.round(rng.uniform(lo, hi, size=shape) * 256) / 256
    return np.where(rng.random(shape) < density, d, 0.0)


# -- KITTI ----------------------------------------------------------------------------------


def write_calib(path: Path, k2: np.ndarray, k3: np.ndarray, baseline: float = 0.537) -> None:
    p2 = np.hstack([k2, [[44.857], [0.2163], [0.002745]]])
    p3 = np.hstack([k3, [[-baseline * k3[0, 0]], [0.0], [0.0]]])
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for cam in range(4):
        lines += [f"S_0{cam}: 1.392000e+03 5.120000e+02",
                  f"K_0{cam}: " + " ".join(f"{v:e}" for v in np.eye(3).ravel()),
                  f"D_0{cam}: 0 0 0 0 0", f"R_0{cam}: " + " ".join(["1", "0", "0", "0", "1", "0", "0", "0", "1"]),
                  f"T_0{cam}: 0 0 0", f"S_rect_0{cam}: 1.242000e+03 3.750000e+02",
                  f"R_rect_0{cam}: 1 0 0 0 1 0 0 0 1"]
        p = p2 if cam == 2 else p3 if cam == 3 else np.hstack([np.eye(3), np.zeros((3, 1))])
        lines.append(f"P_rect_0{cam}: " + " ".join(f"{v:.12e}" for v in p.ravel()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def write_kitti(root: Path, *, h=24, w=40, frames=(5, 6, 7, 8), n_val=2, gt_every=2,
                drive="2011_09_26_drive_0001_sync", val_size=(16, 32)) -> dict:
    """One training drive (raw frames ``frames[0]-1 .. frames[-1]+1``, velodyne_raw for ``frames``)
    and ``n_val`` val_selection_cropped frames. Returns the written values."""
    date = drive[:10]
    write_calib(root / date / "calib_cam_to_cam.txt", KITTI_K, KITTI_K3)
    out = {"sparse": {}, "gt": {}, "val": []}
    for cam in ("image_02", "image_03"):
        for f in range(frames[0] - 1, frames[-1] + 2):
            write_rgb(root / date / drive / cam / "data" / f"{f:010d}.png", frame_image(f, h, w))
        for f in frames:
            d = sparse_metres((h, w), 0.1, seed=f)
            write_u16(root / "train" / drive / "proj_depth" / "velodyne_raw" / cam / f"{f:010d}.png", d * 256)
            out["sparse"][(cam, f)] = d
            if f % gt_every == 0:
                g = sparse_metres((h, w), 0.5, seed=100 + f)
                write_u16(root / "train" / drive / "proj_depth" / "groundtruth" / cam / f"{f:010d}.png", g * 256)
                out["gt"][(cam, f)] = g
    sel = root / "depth_selection" / "val_selection_cropped"
    vh, vw = val_size
    for i in range(n_val):
        stem = f"2011_09_26_drive_0002_sync_{{}}_{i:010d}_image_02"
        img = frame_image(1000 + i, vh, vw)
        d = sparse_metres((vh, vw), 0.1, seed=500 + i)
        g = sparse_metres((vh, vw), 0.5, seed=600 + i)
        k = KITTI_K.copy()
        k[0, 2] -= 13 + i  # the cropped frames' own intrinsics
        write_rgb(sel / "image" / (stem.format("image") + ".png"), img)
        write_u16(sel / "velodyne_raw" / (stem.format("velodyne_raw") + ".png"), d * 256)
        write_u16(sel / "groundtruth_depth" / (stem.format("groundtruth_depth") + ".png"), g * 256)
        (sel / "intrinsics").mkdir(parents=True, exist_ok=True)
        np.savetxt(sel / "intrinsics" / (stem.format("image") + ".txt"), k.reshape(1, 9))
        out["val"].append({"key": stem.format("image"), "image": img, "sparse": d, "gt": g, "K": k})
    return out


# -- Virtual KITTI 2 ------------------------------------------------------------------------


def write_vkitti(root: Path, *, h=30, w=50, scenes=("Scene01", "Scene02"), variations=("clone",),
                 n_frames=4, step=0.5) -> dict:
    """rgb/depth/textgt trees; the camera moves ``step`` m along z per frame (world->camera
    extrinsic ``t = (0, 0, -step*f)``); frame 2 of Camera_0 moves 6 m (fails the parallax check)."""
    out = {"depth_cm": {}, "K": {}, "extrinsic": {}}
    for scene in scenes:
        for var in variations:
            base = root / scene / var
            intr, extr = ["frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"], [
                "frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1"]
            for f in range(n_frames):
                for cam in (0, 1):
                    write_rgb(base / "frames" / "rgb" / f"Camera_{cam}" / f"rgb_{f:05d}.jpg",
                              frame_image(f + 10 * cam, h, w), quality=100)
                    rng = np.random.default_rng(f + 7 * cam)
                    cm = rng.integers(150, 9000, size=(h, w)).astype(np.uint16)
                    cm[:3, :] = 65535  # sky
                    write_u16(base / "frames" / "depth" / f"Camera_{cam}" / f"depth_{f:05d}.png", cm)
                    out["depth_cm"][(scene, var, cam, f)] = cm
                    fx, cx = 725.0087 + cam, 620.5 - f
                    intr.append(f"{f} {cam} {fx} 725.0087 {cx} 187")
                    out["K"][(scene, var, cam, f)] = (fx, 725.0087, cx, 187.0)
                    tz = -step * f - (6.0 if (cam == 0 and f >= 2) else 0.0)
                    e = np.eye(4)
                    e[:3, 3] = [0.532725 * cam, 0, tz]
                    out["extrinsic"][(scene, var, cam, f)] = e
                    extr.append(f"{f} {cam} " + " ".join(str(v) for v in e.ravel()))
            base.mkdir(parents=True, exist_ok=True)
            (base / "intrinsic.txt").write_text("\n".join(intr) + "\n")
            (base / "extrinsic.txt").write_text("\n".join(extr) + "\n")
    return out


def write_kitti_masks(kitti_root: Path, *, h=30, w=50, n=3) -> dict:
    """velodyne_raw maps of a 2011_09_28 drive (the VKITTI mask pool)."""
    out = {}
    drive = "2011_09_28_drive_0001_sync"
    for i in range(n):
        d = sparse_metres((h, w), 0.2, seed=900 + i)
        rel = f"train/{drive}/proj_depth/velodyne_raw/image_02/{i:010d}.png"
        write_u16(kitti_root / rel, d * 256)
        out[rel] = d > 0
    return out


# -- VOID -----------------------------------------------------------------------------------


def write_void(root: Path, *, h=24, w=32, train_seqs=("birthplace_of_internet",), n_train=45,
               test_seqs=("classroom6",), n_test=3, density=1500) -> dict:
    """void_release/void_<density>: lists + files; poses translate 0.01 m per frame along x."""
    out = {"sparse": {}, "gt": {}, "validity": {}}
    lists = {f"{s}_{k}": [] for s in ("train", "test") for k in
             ("image", "sparse_depth", "validity_map", "ground_truth", "absolute_pose", "intrinsics")}
    folder = f"void_{density}"
    for split, seqs, n in (("train", train_seqs, n_train), ("test", test_seqs, n_test)):
        for seq in seqs:
            data = root / folder / "data" / seq
            data.mkdir(parents=True, exist_ok=True)
            np.savetxt(data / "K.txt", VOID_K)
            for f in range(n):
                ts = f"{1552097950 + f}.{f:04d}"
                rel = f"{folder}/data/{seq}"
                write_rgb(data / "image" / f"{ts}.png", frame_image(f, h, w))
                d = sparse_metres((h, w), 0.05, seed=f, lo=0.3, hi=6.0)
                valid = (d > 0) & (np.arange(w)[None, :] % 2 == 0)  # half the points "invalid"
                g = sparse_metres((h, w), 0.7, seed=50 + f, lo=0.3, hi=6.0)
                write_u16(data / "sparse_depth" / f"{ts}.png", d * 256)
                write_u16(data / "validity_map" / f"{ts}.png", valid * 256)
                write_u16(data / "ground_truth" / f"{ts}.png", g * 256)
                pose = np.eye(4)[:3]
                pose[0, 3] = 0.01 * f
                (data / "absolute_pose").mkdir(exist_ok=True)
                np.savetxt(data / "absolute_pose" / f"{ts}.txt", pose)
                for k, sub in (("image", "image"), ("sparse_depth", "sparse_depth"),
                               ("validity_map", "validity_map"), ("ground_truth", "ground_truth")):
                    lists[f"{split}_{k}"].append(f"{rel}/{sub}/{ts}.png")
                lists[f"{split}_absolute_pose"].append(f"{rel}/absolute_pose/{ts}.txt")
                lists[f"{split}_intrinsics"].append(f"{rel}/K.txt")
                key = f"{rel}/image/{ts}.png"
                out["sparse"][key], out["gt"][key], out["validity"][key] = d, g, valid
    for name, lines in lists.items():
        (root / folder / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return out


# -- ScanNet .sens --------------------------------------------------------------------------


def sens_bytes(colour_jpegs: list[bytes], depths_mm: list[np.ndarray], poses: list[np.ndarray],
               k_colour: np.ndarray, colour_size=(968, 1296), depth_shift=1000.0) -> bytes:
    """A version-4 ``.sens`` stream, little-endian, as SensReader's SensorData reads it."""
    name = b"StructureSensor"
    k4 = np.eye(4, dtype=np.float32)
    k4[:3, :3] = k_colour
    kd = np.eye(4, dtype=np.float32)
    kd[:3, :3] = [[577.6, 0, 318.9], [0, 578.7, 242.7], [0, 0, 1]]
    dh, dw = depths_mm[0].shape
    parts = [struct.pack("<I", 4), struct.pack("<Q", len(name)), name,
             k4.tobytes(), np.eye(4, dtype="<f4").tobytes(), kd.tobytes(), np.eye(4, dtype="<f4").tobytes(),
             struct.pack("<iiIIII", 2, 1, colour_size[1], colour_size[0], dw, dh),
             struct.pack("<f", depth_shift), struct.pack("<Q", len(colour_jpegs))]
    for i, (jpg, dmm, pose) in enumerate(zip(colour_jpegs, depths_mm, poses)):
        dz = zlib.compress(np.asarray(dmm, "<u2").tobytes())
        parts += [np.asarray(pose, "<f4").tobytes(), struct.pack("<QQQQ", 1000 * i, 1000 * i + 5,
                                                                 len(jpg), len(dz)), jpg, dz]
    parts.append(struct.pack("<Q", 0))  # no IMU frames
    return b"".join(parts)


def write_scannet(root: Path, *, train=("scene0000_00",), test=("scene0707_00",), n_frames=5,
                  colour_size=(968, 1296), lists=True) -> dict:
    k = np.array([[1169.6, 0, 646.3], [0, 1167.1, 489.9], [0, 0, 1]], np.float32)
    out = {"K": k, "depth_mm": {}, "poses": {}}
    for folder, scenes in (("scans", train), ("scans_test", test)):
        for scene in scenes:
            jpgs, depths, poses = [], [], []
            for f in range(n_frames):
                rgb = frame_image(f, *colour_size)
                rgb[:40, :80] = frame_colour(f)  # survives the area resize and the crop
                jpgs.append(cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                                         [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
                dmm = np.random.default_rng(f).integers(400, 4800, size=(480, 640)).astype(np.uint16)
                dmm[:, :100] = 0  # holes
                depths.append(dmm)
                pose = np.eye(4)
                pose[2, 3] = 0.05 * f
                poses.append(pose)
                out["depth_mm"][(scene, f)] = dmm
                out["poses"][(scene, f)] = pose
            path = root / folder / scene / f"{scene}.sens"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(sens_bytes(jpgs, depths, poses, k, colour_size))
    if lists:
        (root / "scannetv2_train.txt").write_text("\n".join(train) + "\n")
        (root / "scannetv2_val.txt").write_text("")
        (root / "scannetv2_test.txt").write_text("\n".join(test) + "\n")
    return out


# -- NYU Depth v2 ---------------------------------------------------------------------------


def write_nyu(root: Path, *, n_labeled=4, test=(2, 4), scene="bedroom_0001", n_raw=24) -> dict:
    """``nyu_depth_v2_labeled.mat`` (HDF5 with a 512-byte user block, MATLAB's transposed
    layout), ``splits.mat`` (MATLAB v5) and one raw scene of PPM/PGM dumps."""
    import h5py
    from scipy.io import savemat

    rng = np.random.default_rng(0)
    images = np.stack([frame_image(i, 480, 640) for i in range(n_labeled)])  # (N, 480, 640, 3)
    depths = rng.uniform(0.5, 6.0, size=(n_labeled, 480, 640)).astype(np.float32)
    with h5py.File(root / "nyu_depth_v2_labeled.mat", "w", userblock_size=512) as f:
        f["images"] = images.transpose(0, 3, 2, 1)  # (N, 3, 640, 480) as h5py sees MATLAB's
        f["depths"] = depths.transpose(0, 2, 1)  # (N, 640, 480)
        f["rawDepths"] = depths.transpose(0, 2, 1)
    savemat(root / "splits.mat", {"testNdxs": np.array(test, np.float64).reshape(-1, 1),
                                  "trainNdxs": np.array([i for i in range(1, n_labeled + 1)
                                                         if i not in test], np.float64).reshape(-1, 1)})
    folder = root / "bedrooms_part1" / scene
    folder.mkdir(parents=True, exist_ok=True)
    raws = {}
    for f in range(n_raw):
        t_rgb = 1294439283.0 + 0.1 * f
        t_dep = t_rgb - 0.01
        rgb = frame_image(f, 480, 640)
        ppm = b"P6\n640 480\n255\n" + rgb.tobytes()
        (folder / f"r-{t_rgb:.6f}-{1000 + f}.ppm").write_bytes(ppm)
        raw = np.full((480, 640), 2047, np.uint16)
        raw[40:440, 40:600] = 700 + (np.arange(560)[None, :] % 200) + f  # 0.9-1.5 m
        (folder / f"d-{t_dep:.6f}-{2000 + f}.pgm").write_bytes(
            b"P5\n640 480\n65535\n" + raw.astype(">u2").tobytes())
        raws[f] = raw
    (folder / "INDEX.txt").write_text("")
    return {"images": images, "depths": depths, "test": list(test), "raw": raws, "scene": f"bedrooms_part1/{scene}"}


# -- Waymo ----------------------------------------------------------------------------------


def waymo_scene(n_frames=3, size=(48, 64), top_shape=(8, 40), seed=0) -> dict:
    """Lidar range images whose returns land in the FRONT camera, and the per-pixel depth they
    must give. The camera sits at the vehicle origin looking along +x; the TOP lidar sits 2 m up.
    Each valid return gets a unique pixel; its camera depth is its x in the vehicle frame."""
    rng = np.random.default_rng(seed)
    h, w = size
    f_u = f_v = 40.0
    c_u, c_v = w / 2, h / 2
    cam_ext = np.eye(4)  # camera -> vehicle: 1 m ahead, 0.2 m left of the vehicle origin
    cam_ext[:2, 3] = [1.0, 0.2]
    yaw = 0.1  # the TOP lidar is turned by 0.1 rad and sits 2 m up
    lid_ext = np.eye(4)
    lid_ext[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    lid_ext[2, 3] = 2.0
    lh, lw = top_shape
    incl = np.linspace(-0.3, 0.05, lh)  # increasing: row 0 (reversed) is the highest
    frames = []
    for f in range(n_frames):
        ranges = np.zeros((lh, lw, 4), np.float32)
        proj = np.zeros((lh, lw, 6), np.int32)
        rows_inc = incl[::-1]
        az = ((lw - np.arange(lw) - 0.5) / lw * 2 - 1) * np.pi
        truth = {}
        used = set()
        for r in range(lh):
            for c in range(lw):
                if abs(az[c]) > 0.6 or rng.random() < 0.2:
                    continue
                rng_m = rng.uniform(5, 60)
                ranges[r, c, 0] = rng_m
                a = az[c] - yaw  # the column's azimuth in the vehicle frame is az[c]
                p_local = rng_m * np.array([np.cos(rows_inc[r]) * np.cos(a),
                                            np.cos(rows_inc[r]) * np.sin(a), np.sin(rows_inc[r])])
                p = lid_ext[:3, :3] @ p_local + lid_ext[:3, 3]
                x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
                if (x, y) in used:
                    continue
                used.add((x, y))
                if r % 2:
                    proj[r, c] = [2, 5, 5, 1, x, y]  # FRONT as the second projection
                else:
                    proj[r, c] = [1, x, y, 0, 0, 0]
                truth[(y, x)] = (float(p[0] - cam_ext[0, 3]), r)  # camera x = depth
        pose = np.eye(4)
        pose[0, 3] = 1.5 * f  # drives forward 1.5 m per frame
        frames.append({"ranges": ranges, "proj": proj, "truth": truth, "pose": pose,
                       "timestamp": 1_550_000_000_000_000 + 100_000 * f,
                       "jpeg": cv2.imencode(".jpg", cv2.cvtColor(frame_image(f, h, w), cv2.COLOR_RGB2BGR))[1].tobytes()})
    return {"frames": frames, "intrinsic": [f_u, f_v, c_u, c_v, 0, 0, 0, 0, 0], "cam_ext": cam_ext,
            "lid_ext": lid_ext, "incl": incl, "size": size}


def write_waymo_v2(root: Path, scene: dict, split="training", context="ctx_0001") -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    h, w = scene["size"]
    rows = {c: [] for c in ("camera_image", "camera_calibration", "lidar", "lidar_calibration",
                            "lidar_camera_projection", "vehicle_pose")}
    for fr in scene["frames"]:
        ts = fr["timestamp"]
        for cam in (1, 2):  # FRONT and FRONT_LEFT
            rows["camera_image"].append({"key.segment_context_name": context, "key.frame_timestamp_micros": ts,
                                         "key.camera_name": cam, "[CameraImageComponent].image": fr["jpeg"]})
        rows["lidar"].append({"key.segment_context_name": context, "key.frame_timestamp_micros": ts,
                              "key.laser_name": 1,
                              "[LiDARComponent].range_image_return1.values": fr["ranges"].ravel().tolist(),
                              "[LiDARComponent].range_image_return1.shape": list(fr["ranges"].shape),
                              "[LiDARComponent].range_image_return2.values": np.zeros(fr["ranges"].size).tolist(),
                              "[LiDARComponent].range_image_return2.shape": list(fr["ranges"].shape)})
        rows["lidar_camera_projection"].append({
            "key.segment_context_name": context, "key.frame_timestamp_micros": ts, "key.laser_name": 1,
            "[LiDARCameraProjectionComponent].range_image_return1.values": fr["proj"].ravel().tolist(),
            "[LiDARCameraProjectionComponent].range_image_return1.shape": list(fr["proj"].shape),
            "[LiDARCameraProjectionComponent].range_image_return2.values": np.zeros(fr["proj"].size, int).tolist(),
            "[LiDARCameraProjectionComponent].range_image_return2.shape": list(fr["proj"].shape)})
        rows["vehicle_pose"].append({"key.segment_context_name": context, "key.frame_timestamp_micros": ts,
                                     "[VehiclePoseComponent].world_from_vehicle.transform": fr["pose"].ravel().tolist()})
    f_u, f_v, c_u, c_v = scene["intrinsic"][:4]
    for cam in ("FRONT", "FRONT_LEFT"):  # names as strings, as some real files store them
        rows["camera_calibration"].append({
            "key.segment_context_name": context, "key.camera_name": cam,
            **{f"[CameraCalibrationComponent].intrinsic.{k}": v for k, v in
               zip(("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3"), scene["intrinsic"])},
            "[CameraCalibrationComponent].extrinsic.transform": scene["cam_ext"].ravel().tolist(),
            "[CameraCalibrationComponent].width": w, "[CameraCalibrationComponent].height": h})
    rows["lidar_calibration"].append({
        "key.segment_context_name": context, "key.laser_name": 1,
        "[LiDARCalibrationComponent].extrinsic.transform": scene["lid_ext"].ravel().tolist(),
        "[LiDARCalibrationComponent].beam_inclination.values": scene["incl"].tolist(),
        "[LiDARCalibrationComponent].beam_inclination.min": float(scene["incl"][0]),
        "[LiDARCalibrationComponent].beam_inclination.max": float(scene["incl"][-1])})
    for comp, data in rows.items():
        path = root / split / comp / f"{context}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(data), path)


# protobuf wire encoding, for the v1 fixture
def _varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def _field(number: int, wire: int, payload: bytes) -> bytes:
    return _varint(number << 3 | wire) + payload


def _msg(number: int, body: bytes) -> bytes:
    return _field(number, 2, _varint(len(body)) + body)


def _int(number: int, v: int) -> bytes:
    return _field(number, 0, _varint(v))


def _double(number: int, v: float) -> bytes:
    return _field(number, 1, struct.pack("<d", v))


def _transform(m: np.ndarray) -> bytes:
    return b"".join(_double(1, float(v)) for v in np.asarray(m).ravel())


def _packed_doubles(number: int, values) -> bytes:
    return _msg(number, np.asarray(values, "<f8").tobytes())


def _matrix_float(a: np.ndarray) -> bytes:
    return _msg(1, np.asarray(a, "<f4").ravel().tobytes()) + _msg(2, b"".join(_int(1, d) for d in a.shape))


def _matrix_int(a: np.ndarray) -> bytes:
    return _msg(1, b"".join(_varint(int(v)) for v in np.asarray(a).ravel())) + \
        _msg(2, _msg(1, b"".join(_varint(d) for d in a.shape)))


def waymo_frame_bytes(scene: dict, fr: dict, context="ctx_v1") -> bytes:
    h, w = scene["size"]
    cam_cal = _int(1, 1) + _packed_doubles(2, scene["intrinsic"]) + _msg(3, _transform(scene["cam_ext"])) \
        + _int(4, w) + _int(5, h)
    other_cam = _int(1, 2) + _packed_doubles(2, scene["intrinsic"]) + _msg(3, _transform(np.eye(4))) \
        + _int(4, w) + _int(5, h)
    las_cal = _int(1, 1) + b"".join(_double(2, float(v)) for v in scene["incl"]) \
        + _double(3, float(scene["incl"][0])) + _double(4, float(scene["incl"][-1])) \
        + _msg(5, _transform(scene["lid_ext"]))
    context_msg = _msg(1, context.encode()) + _msg(2, other_cam) + _msg(2, cam_cal) + _msg(3, las_cal)
    ri = _msg(2, zlib.compress(_matrix_float(fr["ranges"]))) + _msg(3, zlib.compress(_matrix_int(fr["proj"])))
    laser = _int(1, 1) + _msg(2, ri)
    images = _msg(4, _int(1, 2) + _msg(2, b"not the front image")) + _msg(4, _int(1, 1) + _msg(2, fr["jpeg"]))
    return _msg(1, context_msg) + _int(2, fr["timestamp"]) + _msg(3, _transform(fr["pose"])) + images + _msg(5, laser)


def write_tfrecord(path: Path, records: list[bytes]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        for r in records:
            fh.write(struct.pack("<Q", len(r)) + b"\0\0\0\0" + r + b"\0\0\0\0")
