"""Draw one moment of the environment (render_mode="rgb_array") to a PNG: the event, the
policy (a constant action, or the greedy action of an ONNX policy run by onnxruntime) and
the number of steps are arguments. Writes the PNG with zlib alone.

    python python/examples/render_frame.py --event 819 --steps 30 --out frame.png
"""

import argparse
import struct
import zlib

import gymnasium as gym
import numpy as np

import cyclesafe  # noqa: F401  (registers cyclesafe/CyclistPassing-v0)


def write_png(path: str, img: np.ndarray) -> None:
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--event", type=int, default=None, help="the store's event id (default: drawn with --seed)")
    p.add_argument("--split", default="test")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--policy", default=None, help="an ONNX policy file (default: keep speed and heading)")
    p.add_argument("--profile", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="frame.png")
    a = p.parse_args()
    env = gym.make("cyclesafe/CyclistPassing-v0", split=a.split, profile=a.profile, render_mode="rgb_array")
    options = None if a.event is None else {"event_id": a.event}
    obs, info = env.reset(seed=a.seed, options=options)
    actions = env.unwrapped.simulator.actions
    steady = next(i for i, (accel, yaw) in enumerate(actions) if accel == 0.0 and yaw == 0.0)
    session = None
    if a.policy:
        import onnxruntime

        session = onnxruntime.InferenceSession(a.policy)
    for _ in range(a.steps):
        action = steady if session is None else int(np.argmax(session.run(None, {"observation": obs[None, :]})[0]))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    write_png(a.out, env.render())
    print(f"event {info['event_id']} at t = {info['time']:.1f} s (V = {info['value']:.2f} m): {a.out}")


if __name__ == "__main__":
    main()
