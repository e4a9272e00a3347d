"""Test campaigns: many lockstep cases, each judged against its pass criteria.

`model` is what a campaign is (its frozen dataclasses, and its cases), `parse` the
campaign file read into them (every error named with its key), `figures` a case's
result (the one definition of a report's row, and its verdict from the run's records),
`report` the tables and the summary. All of it is the ground floor's: the command that
runs the cases, locally or on a Dask cluster, is `rig.cli.campaign` (it assembles
controller and simulator, which this package may not import).
"""
