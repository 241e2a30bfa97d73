"""A pure-pursuit policy served to the guard (a pure function of the queried state).

    python clients/python/examples/pure_pursuit.py --domain mine --name pp \
        --track plant/tracks/rounded_rectangle.csv --speed 10
"""

import argparse
import math
import sys

import delayguard as dg


def load_track(path):
    pts = []
    for line in open(path, encoding="utf-8"):
        if line.strip() and not line.startswith("#"):
            x, y = line.split(",")[:2]
            pts.append((float(x), float(y)))
    return pts


def make_policy(track, speed_mps, wheelbase_m=3.0, lookahead_s=0.6, min_lookahead_m=4.0):
    def policy(s):
        # Closest centre-line point, then walk ahead by the look-ahead distance.
        i = min(range(len(track)), key=lambda k: (track[k][0] - s.x_m) ** 2 + (track[k][1] - s.y_m) ** 2)
        ld = max(min_lookahead_m, lookahead_s * abs(s.speed_mps))
        j, walked = i, 0.0
        while walked < ld:
            nxt = (j + 1) % len(track)
            walked += math.dist(track[j], track[nxt])
            j = nxt
        dx, dy = track[j][0] - s.x_m, track[j][1] - s.y_m
        alpha = math.atan2(dy, dx) - s.yaw_rad
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        steer = math.atan2(2.0 * wheelbase_m * math.sin(alpha), math.hypot(dx, dy))
        steer = max(-0.6, min(0.6, steer))
        accel = max(-4.0, min(2.0, 1.5 * (speed_mps - s.speed_mps)))
        return steer, accel

    return policy


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--domain", required=True)
    ap.add_argument("--name", default="pp")
    ap.add_argument("--track", required=True, help="centre-line CSV: x_m,y_m[,...] per row")
    ap.add_argument("--speed", type=float, default=10.0, help="cruise speed, m/s")
    ap.add_argument("--wake", choices=["event", "busy"], default="event")
    args = ap.parse_args()
    policy = make_policy(load_track(args.track), args.speed)
    ready = lambda server: print("READY", server.service_name, flush=True)  # noqa: E731
    answered = dg.serve(policy, name=args.name, domain=args.domain, wake=args.wake, on_ready=ready)
    print(f"answered {answered} queries", file=sys.stderr)


if __name__ == "__main__":
    main()
