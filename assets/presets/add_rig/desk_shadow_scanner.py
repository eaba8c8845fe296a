# ScanLab rig preset: a desk shadow scanner (Bouguet-Perona: lamp, stick, desk and back wall)
import bpy
bpy.ops.scanlab.add_rig(kind="shadow", settings="steps=100 lamp_radius=0.01 resolution_x=320 resolution_y=240 samples=16")
