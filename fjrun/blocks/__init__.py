"""Blocks of the closed loop: plants, measurements (sensors), controllers, actuators.

Each block kind is one module (its spec model, parameter packing, state and
signal names, label and compiled functions); :mod:`fjrun.blocks.registry` lists
them, :mod:`fjrun.build` packs them into the two tables of the fixed compiled
interface (:mod:`fjrun.blocks.layout`) and :mod:`fjrun.blocks.loop` runs the
chain measurement -> controller -> actuator -> plant. See docs/extending.md.
"""
