"""`rovshield demo`: the whole on-vehicle system against the SITL stub, with and without the shield.

launch.py starts the processes, missions.py flies the missions over the bus, report.py reads
the MCAP logs back and draws the report. hil.py is the hardware-in-the-loop set-up
(`--vehicle`): the vehicle's reported pose in a virtual cage (docs/hil.md).
"""
