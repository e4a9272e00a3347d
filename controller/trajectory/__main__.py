"""`python3 -m controller.trajectory`: what step(), stop() and the acceptance checks cost."""

from controller.trajectory.cost import benchmark

print(f"{'':42s} {'mean':>9s} {'p50':>9s} {'p99':>9s}  (us)")
for name, (mean, p50, p99) in benchmark().items():
    print(f"{name:42s} {mean:9.2f} {p50:9.2f} {p99:9.2f}")
