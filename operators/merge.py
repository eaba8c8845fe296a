"""SCANLAB_OT_align_merge: the range pipeline on selected scanned objects.

The selected mesh objects (results, imported PLYs) are the scans; their current transforms are
the manual initial alignment (the artist drags them roughly into place). Every overlapping pair
is refined by the robust ICP (feature-based starts beside the given alignment), the poses are
relaxed together (:func:`core.surface.merge.register_scans`), the refined transforms are written
back to the objects, and the volumetric merge (:func:`core.surface.merge.fuse_posed`) is added
as a new result. The active object stays where it is: it is the reference frame.

Headless it blocks; from the UI the work runs in a worker thread while a modal timer shows
progress; Esc cancels. Blender data is read before the thread starts and written after it ends.
"""

import json

import bpy
import numpy as np
from mathutils import Matrix

from ..addon import importers
from ..core.errors import ScanLabError
from ..core.surface._common import estimate_normals, vertex_normals
from .common import WorkerJob, parse_assignments


def _scan_arrays(obj):
    """Local vertices (N, 3), unit normals (N, 3) and whether the normals were estimated."""
    me = obj.data
    n = len(me.vertices)
    pts = np.empty(n * 3, np.float64)
    me.vertices.foreach_get("co", pts)
    pts = pts.reshape(-1, 3)
    attr = me.attributes.get(importers.NORMAL_ATTRIBUTE)
    if attr is not None and attr.domain == "POINT" and attr.data_type == "FLOAT_VECTOR":
        nrm = np.empty(n * 3, np.float64)
        attr.data.foreach_get("vector", nrm)
        return pts, nrm.reshape(-1, 3), False
    if len(me.polygons):
        me.calc_loop_triangles()
        tris = np.empty(len(me.loop_triangles) * 3, np.int64)
        me.loop_triangles.foreach_get("vertices", tris)
        return pts, vertex_normals(pts, tris.reshape(-1, 3)), False
    return pts, estimate_normals(pts, orient="outward"), True


class SCANLAB_OT_align_merge(WorkerJob, bpy.types.Operator):
    """Align the selected scans (their current transforms are the rough alignment), write the
    refined transforms back and add the merged mesh as a new result"""

    bl_idname = "scanlab.align_merge"
    bl_label = "Align and Merge"
    bl_options = {"REGISTER", "UNDO"}

    # like the panel's ``fuse`` (addon/properties.py) but without NONE: merging needs a mesh
    method: bpy.props.EnumProperty(
        name="Merge", default="TSDF",
        items=(("TSDF", "TSDF", "volumetric (signed-distance) fusion of the oriented points"),
               ("POISSON", "Poisson", "screened Poisson reconstruction")),
        description="Volumetric method of the merged mesh")
    params: bpy.props.StringProperty(
        name="Parameters",
        description="NAME=VALUE pairs: voxel_frac, min_overlap, coarse, icp_method, icp_trim, "
                    "relax_iterations, samples; tsdf: resolution, voxel_size, truncation; "
                    "poisson: depth, screening, trim")
    write_transforms: bpy.props.BoolProperty(
        name="Move the scans", default=True,
        description="Write the refined transforms back to the selected objects")

    @classmethod
    def poll(cls, context):
        sel = [o for o in context.selected_objects if o.type == "MESH"]
        return len(sel) >= 2

    def _setup(self, context):
        from ..core.surface.merge import resolve_params
        sel = [o for o in context.selected_objects if o.type == "MESH"]
        active = context.active_object
        if active in sel:  # the active object is the reference frame
            sel.remove(active)
            sel.insert(0, active)
        if len(sel) < 2:
            raise ScanLabError("Align and Merge: select at least two mesh objects (scans)")
        params = parse_assignments(self.params)
        resolve_params(params)  # a bad parameter fails before any work
        points, normals, notes = [], [], []
        for o in sel:
            if len(o.data.vertices) < 20:
                raise ScanLabError(f"Align and Merge: {o.name} has fewer than 20 vertices")
            p, n, est = _scan_arrays(o)
            points.append(p)
            normals.append(n)
            if est:
                notes.append(o.name)
        return {"objects": [o.name for o in sel], "points": points, "normals": normals,
                "init": [np.array(o.matrix_world, dtype=np.float64) for o in sel],
                "params": params, "method": self.method.lower(), "estimated": notes}

    @staticmethod
    def _run(job, progress=None, cancelled=None):
        from ..core.progress import subrange
        from ..core.surface.merge import fuse_posed, register_scans, registration_json
        reg = register_scans(job["points"], job["normals"], init_poses=job["init"],
                             params=job["params"], names=job["objects"],
                             progress=subrange(progress, 0.0, 0.7), cancelled=cancelled)
        if len(reg.unmatched) == len(job["points"]) - 1:
            raise ScanLabError(f"Align and Merge: no scan overlaps {job['objects'][0]}; "
                               "drag them roughly into place first")
        mesh = fuse_posed(job["points"], job["normals"], reg.poses, job["method"],
                          job["params"], progress=subrange(progress, 0.7, 1.0),
                          cancelled=cancelled)
        return reg, mesh, registration_json(reg, job["objects"])

    def _finish(self, context, job, done, seconds):
        reg, mesh, body = done
        base = job["init"][0]
        if self.write_transforms:
            for name, P in zip(job["objects"], reg.poses):
                obj = bpy.data.objects.get(name)
                if obj is not None and P is not None:
                    # P maps the scan's own frame into the reference scan's own frame
                    obj.matrix_world = Matrix((base @ P).tolist())
        meta = {"scanlab_method": f"merge ({job['method']})",
                "scanlab_seconds": round(seconds, 3),
                "scanlab_merge": json.dumps({k: body[k] for k in (
                    "scans", "unmatched", "loop_closure_before", "loop_closure_after")})}
        obj = importers.import_result(mesh, "merged mesh", metadata=meta)
        obj.matrix_world = Matrix(base.tolist())
        s = context.scene.scanlab
        item = s.results.add()
        item.object_name, item.method, item.folder = obj.name, "merge", ""
        lb, la = body["loop_closure_before"]["rms_m"], body["loop_closure_after"]["rms_m"]
        item.summary = f"{len(job['objects']) - len(reg.unmatched)} scans, loop {lb:.2g} -> " \
                       f"{la:.2g} m"
        s.results_index = len(s.results) - 1
        s.status = f"merge: {seconds:.1f} s"
        msg = (f"merged {len(job['objects']) - len(reg.unmatched)} scans into {obj.name!r} "
               f"in {seconds:.1f} s; loop closure {lb:.3g} m -> {la:.3g} m")
        if body["unmatched"]:
            self.report({"WARNING"}, msg + "; left out (overlap no other scan): "
                        + ", ".join(body["unmatched"]))
        else:
            self.report({"INFO"}, msg)
        if job["estimated"]:
            self.report({"INFO"}, "no normals on " + ", ".join(job["estimated"])
                        + ": PCA normals turned away from their centroid")
        return {"FINISHED"}

    @staticmethod
    def _label(job):
        return "Align and Merge"

    @staticmethod
    def _busy(job):
        return "Align and Merge"


CLASSES = (SCANLAB_OT_align_merge,)
