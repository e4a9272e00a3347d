"""`python3 -m rig.telemetry`: what a state sample costs to build."""

from rig.telemetry.cost import benchmark

print(f"{'':34s} {'mean':>8s} {'p50':>8s} {'p99':>8s}  (us)")
for name, (mean, p50, p99) in benchmark().items():
    print(f"{name:34s} {mean:8.2f} {p50:8.2f} {p99:8.2f}")
