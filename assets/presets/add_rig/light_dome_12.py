# ScanLab rig preset: a 12-light dome of distant suns (photometric stereo)
import bpy
bpy.ops.scanlab.add_rig(kind="light_dome", settings="lights=12 light_type=sun resolution_x=256 resolution_y=256 samples=1")
