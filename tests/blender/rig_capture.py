"""Set-up shared by the Blender tests: a rig around an object, captured into a temporary folder."""


def capture(tmp_path_factory, kind, target, **settings):
    """Build a rig of ``kind`` around ``target``, capture it with Cycles and load the capture.

    Parameters
    ----------
    tmp_path_factory : pytest.TempPathFactory
        Gives the capture a new folder (usable from module-scoped fixtures).
    kind : str
        A rig kind (``scanlab.addon.rigs.kinds()``).
    target : str or bpy.types.Object
        A built-in asset's name, built into a freshly reset scene; or an object of the current
        scene, which is then left as it is.
    **settings
        The rig's settings (``resolution_x``, ``samples``...).

    Returns
    -------
    scanlab.core.capture.Capture
    """
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    from scanlab.core.capture import Capture
    if isinstance(target, str):
        scene.reset_scene()
        target = assets.build_asset(target)
    root = rigs.add_rig(kind, target, **settings)
    out = tmp_path_factory.mktemp(kind) / "capture"
    capture_rig(root, str(out))
    return Capture.load(out)
