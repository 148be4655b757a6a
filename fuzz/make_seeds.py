#!/usr/bin/env python3
"""Writes the hand-made seed inputs of every fuzz target into fuzz/seeds/<target>/.

The committed corpora (fuzz/corpus/<target>/) were grown from these by libFuzzer and then
minimized with `cargo fuzz cmin`; rerun this only to start a corpus from scratch. Input layouts
are documented on the target bodies (gravcal_nostd::fuzz_entry, gravcal_host::fuzz_entry).
"""
import hashlib
import os
import random
import struct
import zlib

ROOT = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(ROOT)


def put(target, data):
    if isinstance(data, str):
        data = data.encode()
    d = os.path.join(ROOT, "seeds", target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, hashlib.sha1(data).hexdigest()), "wb") as f:
        f.write(data)


def f32s(*vals):
    return b"".join(struct.pack("<f", v) for v in vals)


# ---- blob: flags, prior (3 f32), u16 feature length, features, blob ----
def heads_blob(c, hp, hc, hi, int8, rng):
    shapes = [(3, hp), (hp, 2 * c), (c, hc), (hc, 3), (c, hi), (hi, 3)]
    payload = b""
    for k, n in shapes:
        if not int8:
            payload += f32s(*[rng.uniform(-1, 1) for _ in range(n * k)])
            payload += f32s(*[rng.uniform(-0.1, 0.1) for _ in range(n)])
        else:
            payload += f32s(0.05)
            payload += f32s(*[0.01 for _ in range(n)])
            payload += f32s(*[rng.uniform(-0.1, 0.1) for _ in range(n)])
            w = bytes(rng.randrange(-127, 128) & 0xFF for _ in range(n * k))
            payload += w + b"\0" * ((-len(w)) % 4)
    header = b"GCHD" + struct.pack("<HBB", 1, 1 if int8 else 0, 0)
    header += struct.pack("<IIIII", c, hp, hc, hi, len(payload))
    body = header + payload
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


rng = random.Random(1)
for int8 in (False, True):
    for dims in ((4, 2, 3, 5), (8, 4, 4, 4)):
        blob = heads_blob(*dims, int8, rng)
        for flags in (0, 1, 3, 7):
            feats = f32s(0.5, 1.0, 0.0, 2.5) if flags & 2 == 0 else bytes([10, 250, 0, 127])
            put("blob", bytes([flags]) + f32s(0.0, 0.0, -1.0) + struct.pack("<H", len(feats))
                + feats + blob)

# ---- mahony: settings byte, then ops (opcode, operands) ----
def small(v, scale=1.0):
    return struct.pack("<h", max(-32768, min(32767, round(v / scale * 1000))))


def op_update(g, a, dt):
    return bytes([0]) + b"".join(small(x) for x in g) + b"".join(small(x) for x in a) + small(dt, 0.05)


def op_raw_update(g, a, dt):
    return bytes([4]) + f32s(*g) + f32s(*a, dt)


defaults = [0.5, 0.1, 0.0, 0.2, 5.0, 1.0, 10.0, 9.80665, 70.0, 2000.0, 0.01, 1.0, 0.2]
rng = random.Random(2)
for settings in (b"\0", b"\1" + f32s(*defaults),
                 b"\1" + f32s(*(defaults[:2] + [20.0] + defaults[3:]))):
    ops = b""
    for i in range(60):
        g = [rng.gauss(0, 0.5) for _ in range(3)]
        a = [rng.gauss(0, 0.5), rng.gauss(0, 0.5), 9.81 + rng.gauss(0, 1)]
        ops += op_update(g, a, 0.01)
    ops += op_raw_update([0.1, 0.0, 0.0], [0.0, 0.0, 9.81], 0.01)
    ops += bytes([1]) + small(0.1) * 3 + small(0.01, 0.05)          # gyro-only
    ops += bytes([2]) + small(1.0) + small(0) * 3 + small(0.01, 0.1) * 3  # set_state
    ops += bytes([3])                                               # reset
    put("mahony", settings + ops)

# ---- imu_csv: selector byte, then CSV ----
H = "t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z"
rows = "".join(f"{0.01*i:.3f},0.01,-0.02,0.03,0.1,0.2,9.81\n" for i in range(5))
put("imu_csv", b"\0" + (H + "\n" + rows).encode())
put("imu_csv", b"\1" + (H + "\n" + rows.replace("9.81", "1.0")).encode())
put("imu_csv", b"\x08" + (H + ",ref\n" + rows.replace("\n", ",1.5\n")).encode())
put("imu_csv", b"\x04" + (H + "\n0,0,0,0,0,0,9.8\n1000000,0,0,0,0,0,9.8\n,1,2\n5,nan,0,0,0,0,1\n").encode())
put("imu_csv", b"\0" + (H + ",true_qw\n0.5,0,0,0,0,0,9.8,1\n0.4,0,0,0,0,0,9.8,\n").encode())

# ---- stray: selector byte, then odometry.csv (even) or imu.csv (odd) ----
odo = "timestamp, frame, x, y, z, qx, qy, qz, qw\n" + "".join(
    f"{0.1*i:.6f}, {i}, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0\n" for i in range(4))
odo += "0.5, 5, 1, 2, 3, 0.7071068, 0.0, 0.0, 0.7071068\n"
put("stray", b"\0" + odo.encode())
put("stray", b"\2" + odo.encode())
imu = "timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z\n" + "".join(
    f"{0.01*i:.6f}, 0.01, -0.98, 0.02, 0.001, 0.002, -0.003\n" for i in range(6))
put("stray", b"\1" + imu.encode())
put("stray", b"\3" + imu.replace("-0.98", "-9.79").encode())

# ---- euroc: selector byte mod 4: poses, camera list, sensor.yaml T_BS, imu0 ----
gt = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n"
gt += "".join(f"{1403636579758555392 + 5000000*i},0.1,0.2,0.3,1.0,0.0,0.0,0.0\n" for i in range(3))
gt += "1403636579778555392,0.1,0.2,0.3,0.0,1.0,0.0,0.0\n"
put("euroc", b"\0" + gt.encode())
cams = "#timestamp [ns],filename\n" + "".join(
    f"{1403636579763555584 + 50000000*i},{1403636579763555584 + 50000000*i}.png\n" for i in range(3))
put("euroc", b"\1" + cams.encode())
EUROC_YAML = ("sensor_type: camera\ncomment: VI-Sensor cam0 (MT9M034)\nT_BS:\n  cols: 4\n  rows: 4\n"
              "  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,\n"
              "         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,\n"
              "        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,\n"
              "         0.0, 0.0, 0.0, 1.0]\n"
              "rate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\n"
              "intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\n"
              "distortion_model: radial-tangential\n"
              "distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n")
put("euroc", b"\2" + EUROC_YAML.encode())
put("euroc", b"\2T_BS:\n  data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n")
imu0 = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
        "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
imu0 += "".join(f"{1403636579758555392 + 5000000*i},-0.099,0.14,0.02,8.1,-0.2,-2.3\n" for i in range(4))
put("euroc", b"\3" + imu0.encode())

# ---- camera: sensor.yaml (even) or w, h (u16 each) + camera_matrix.csv (odd) ----
put("camera", b"\0" + EUROC_YAML.encode())
TUMVI = ("camera_model: pinhole\nintrinsics: [190.97847715128717, 190.9733070521226, "
         "254.93170605935475, 256.8974428996504]\ndistortion_model: equidistant\n"
         "distortion_coefficients: [0.0034823894022493434, 0.0007150348452162257, "
         "-0.0020532361418706202, 0.00020293673591811182]\nresolution: [512, 512]\n")
put("camera", b"\0" + TUMVI.encode())
put("camera", b"\0camera_model: pinhole\nintrinsics: [500, 500, 320, 240]\nresolution: [640, 480]\n")
put("camera", b"\1" + struct.pack("<HH", 1920, 1440) + b"1597.6,0.0,959.2\n0.0,1597.6,719.4\n0.0,0.0,1.0\n")

# ---- manifest: backbone <model>.json (even) or a model folder's manifest.json (odd) ----
put("manifest", b'\0{"format": 1, "name": "efficientnet-lite0", "input_height": 224, '
    b'"input_width": 224, "mean": [127.0, 127.0, 127.0], "std": [128.0, 128.0, 128.0], '
    b'"feature_output": "features", "logits_output": "logits"}')
put("manifest", b'\0{"format": 1, "name": "b0", "input_height": 240, "input_width": 320, '
    b'"mean": [123.675, 116.28, 103.53], "std": [58.395, 57.12, 57.375], '
    b'"feature_output": "features", "logits_output": null}')
with open(os.path.join(REPO, "models", "default", "manifest.json"), "rb") as f:
    put("manifest", b"\1" + f.read())
put("manifest", b'\1{"backbone_sha256": "00ff"}')
