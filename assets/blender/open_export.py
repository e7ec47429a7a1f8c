"""Opens a synchmr export in Blender ready to play; writes it as FBX when asked.

`synchmr export` writes this script beside the file it opens (SETTINGS below says which). It
  1. starts from an empty scene (--keep imports into the open file instead);
  2. sets the frame rate and frame range the file was exported with: Blender frame k is the
     exported frame first_frame + k (glTF carries neither; Blender's USD import keeps its own rate);
  3. imports the file: glTF or USD (one armature per track, the camera, the cloud, the
     trajectory), or the BVH skeletons (one armature per track, named person_NN);
  4. makes the exported camera the scene camera with the exported image size and intrinsics (the
     focal length on a 36 mm sensor, the principal point as lens shift);
  5. with --fbx OUT.fbx writes the scene through Blender's own FBX exporter: the armatures, the
     skinned meshes, the animation baked per frame and the camera.

  blender --python crowd.glb.blender.py                                  open it, ready to play
  blender --background --python crowd.glb.blender.py -- --fbx crowd.fbx  write FBX and quit
  python crowd.glb.blender.py --fbx crowd.fbx                            the same with PyPI's bpy
"""
import argparse
import json
import os
import sys

import bpy

SETTINGS = json.loads(__SYNCHMR_SETTINGS__)


def script_name():
    return os.path.basename(globals().get("__file__", "synchmr export script"))


def arguments():
    if "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1:]
    elif sys.argv and sys.argv[0].endswith(".py"):
        argv = sys.argv[1:]  # `python script.py ...` with the bpy module
    else:
        argv = []
    p = argparse.ArgumentParser(prog=script_name(), description="Opens a synchmr export in Blender.")
    p.add_argument("--fbx", metavar="OUT.fbx", help="also write the scene as FBX")
    p.add_argument("--keep", action="store_true", help="import into the open file, not an empty scene")
    return p.parse_args(argv)


def exported_files():
    here = os.path.dirname(os.path.abspath(globals().get("__file__", ".")))
    paths = [os.path.join(here, f) for f in SETTINGS["files"]]
    for p in paths:
        if not os.path.isfile(p):
            sys.exit(f"{script_name()}: {p} is missing: keep this script in the folder synchmr export wrote it to")
    return paths


def set_timeline(scene):
    fps = SETTINGS["fps"]
    # Blender's rate is an integer over a base: 29.97 = 30 / 1.001.
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    scene.frame_start = 0
    scene.frame_end = max(0, SETTINGS["frames"] - 1)
    cam = SETTINGS["camera"]
    scene.render.resolution_x = cam["width"]
    scene.render.resolution_y = cam["height"]
    scene.render.resolution_percentage = 100


def import_files(paths):
    fmt = SETTINGS["format"]
    initial = {o.name for o in bpy.data.objects}
    if fmt in ("glb", "gltf"):
        bpy.ops.import_scene.gltf(filepath=paths[0])
    elif fmt == "usda":
        bpy.ops.wm.usd_import(filepath=paths[0], set_frame_range=False)
    elif fmt == "bvh":
        for path, track in zip(paths, SETTINGS["tracks"]):
            seen = {o.name for o in bpy.data.objects}
            bpy.ops.import_anim.bvh(
                filepath=path, target="ARMATURE", global_scale=1.0, frame_start=0,
                use_fps_scale=False, update_scene_fps=False, update_scene_duration=False,
                rotate_mode="NATIVE", axis_forward="-Z", axis_up="Y")
            # A list first: renaming re-sorts bpy.data.objects under a running loop.
            new = [o for o in bpy.data.objects if o.name not in seen and o.type == "ARMATURE"]
            for o in new:
                o.name = f"person_{track:02d}"
                shift_keys(o, -1.0)
    else:
        sys.exit(f"{script_name()}: unknown format {fmt!r}")
    return [o for o in bpy.data.objects if o.name not in initial]


def shift_keys(obj, frames):
    """Moves an object's animation by `frames`: Blender's BVH import starts its keys at frame 1 at
    the earliest, where glTF and USD put the first exported frame at 0."""
    action = obj.animation_data.action if obj.animation_data else None
    for fc in (action.fcurves if action else []):
        for kp in fc.keyframe_points:
            kp.co.x += frames
            kp.handle_left.x += frames
            kp.handle_right.x += frames
        fc.update()


def set_camera(scene, objects):
    cams = [o for o in objects if o.type == "CAMERA"]
    if not cams:
        return None
    obj = cams[0]
    scene.camera = obj
    k = SETTINGS["camera"]
    w, h = k["width"], k["height"]
    cam = obj.data
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = 36.0
    cam.lens = k["fx"] * 36.0 / w
    # OpenCV's principal point (pixel centres at integers) as Blender's shift, in units of the
    # image's larger side: the optical axis at ((W - 1) / 2, (H - 1) / 2) is no shift.
    cam.shift_x = ((w - 1) / 2 - k["cx"]) / max(w, h)
    cam.shift_y = (k["cy"] - (h - 1) / 2) / max(w, h)
    cam.clip_start = 0.01
    cam.clip_end = 1000.0
    if abs(k["fx"] - k["fy"]) > 1e-6 * k["fx"]:
        print(f"{script_name()}: fx {k['fx']} and fy {k['fy']} differ; the Blender camera uses fx (square pixels)")
    # In the app (not in the background) look through it.
    screen = getattr(bpy.context, "screen", None)
    for area in (screen.areas if screen else []):
        if area.type == "VIEW_3D":
            area.spaces.active.region_3d.view_perspective = "CAMERA"
    return obj


def write_fbx(path):
    bpy.ops.export_scene.fbx(
        filepath=os.path.abspath(path), object_types={"ARMATURE", "MESH", "CAMERA", "EMPTY"},
        use_mesh_modifiers=False, add_leaf_bones=False, bake_anim=True,
        bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False,
        bake_anim_use_all_actions=False, bake_anim_force_startend_keying=True,
        bake_anim_step=1.0, bake_anim_simplify_factor=0.0, axis_forward="-Z", axis_up="Y")


def main():
    args = arguments()
    paths = exported_files()
    if not args.keep:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    set_timeline(scene)
    objects = import_files(paths)
    set_timeline(scene)  # an importer may have changed the range
    camera = set_camera(scene, objects)
    scene.frame_set(0)
    armatures = [o for o in objects if o.type == "ARMATURE"]
    print(f"{script_name()}: {len(armatures)} armatures, camera {camera.name if camera else 'none (BVH holds skeletons only)'}, "
          f"frames 0-{scene.frame_end} at {SETTINGS['fps']:g} fps (exported frames {SETTINGS['first_frame']}-"
          f"{SETTINGS['first_frame'] + SETTINGS['frames'] - 1})")
    if args.fbx:
        write_fbx(args.fbx)
        print(f"{script_name()}: wrote {args.fbx}")


if __name__ == "__main__":
    main()
