"""Acceptance tests of the gimbal (`rigctl acceptance FILE`): a procedure of tests in
order (frequency response, steps, slew rate, hysteresis, drift at hold), each with its
pass limits, run and judged, and the report an engineer signs.

The ground floor's part (no controller, simulator or roof imported): the procedure's
model (`model`), its TOML parse (`parse`), the figures and the verdict on each limit
with its margin (`verdict`), each kind's program and analysis through `rig.analysis`
(`analyse`), the figures (`figures`) and the report (`report`: Markdown, HTML, JSON).
Where the tests run is the command's, `rig.cli.acceptance`.
"""
