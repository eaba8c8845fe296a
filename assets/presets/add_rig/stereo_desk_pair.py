# ScanLab rig preset: a desk stereo pair (parallel cameras, 35 mm lenses, 320 x 240)
import bpy
bpy.ops.scanlab.add_rig(kind="stereo", settings="focal_mm=35 resolution_x=320 resolution_y=240 samples=16")
