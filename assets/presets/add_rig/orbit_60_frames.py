# ScanLab rig preset: a 60-frame orbit for structure from motion (true poses kept as ground truth)
import bpy
bpy.ops.scanlab.add_rig(kind="orbit", settings="path=orbit frames=60 elevation_deg=20 resolution_x=320 resolution_y=240 samples=16")
