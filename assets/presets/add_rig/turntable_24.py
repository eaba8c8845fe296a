# ScanLab rig preset: a 24-view turntable (the object turns in front of a fixed camera)
import bpy
bpy.ops.scanlab.add_rig(kind="turntable", settings="views=24 elevation_deg=30 resolution_x=320 resolution_y=240 samples=16")
