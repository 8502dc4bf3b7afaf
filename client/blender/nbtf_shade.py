"""nbtf_shade.py -- Blender as a client of nbtfd: render a G-buffer with Cycles
and have the server shade it with an nbtf material (deferred shading).

Debian's Blender 3.4 runs this headless and has no OSL, so the BTF cannot be
a Cycles shader; instead Cycles writes, per pixel, what a BTF needs (UV,
Normal and Position passes and a tangent AOV) to a multilayer OpenEXR, and
nbtfd's POST /v1/materials/{name}:shade turns that file into the shaded
image (proto/PROTOCOL.md, docs/CONVENTIONS.md "G-buffers"). Nothing here
links nbtf: the script speaks HTTP with Python's standard library.

    blender -b [SCENE.blend] --factory-startup --python client/blender/nbtf_shade.py -- \\
        --gbuf gbuf.exr [--server URL --material NAME -o shaded.exr] [options]

Without a .blend (or with --scene) it builds a scene: a UV sphere (or a
plane) of radius 1 at the origin, the camera at 0,-3,2.2 looking at the
origin with a 40 degree vertical field of view, as `nbtf render --scene
sphere|plane` has them. With a .blend it renders that file's camera and
meshes: every mesh needs a UV map, and every material gets the tangent AOV
added (its own shading is not used). Lights: --light X,Y,Z,I (repeatable),
else the scene's point lights (intensity = power / (4 pi) times colour),
else one at 2,-1.5,3 of intensity 12.

Options (after --):
  --gbuf F         where the G-buffer goes (multilayer EXR, float32)
  --server URL     nbtfd to shade on (e.g. http://127.0.0.1:8080); without it
                   only the G-buffer is written (shade it with nbtf shade)
  --material NAME  the server's material (default demo)
  -o F             the shaded image (linear RGB EXR) from the server
  --scene S        sphere | plane: build that scene even with a .blend
  --size WxH       resolution (default 512x512)
  --tiles N        the material repeats N times across the UVs (default 2,
                   as nbtf render's --tiles)
  --light X,Y,Z[,I] a point light (world space; I default 1)
  --codec C        EXR compression: ZIP (default) | NONE | PIZ
  --token T        bearer token, if the server wants one
"""
import json
import math
import os
import sys
import time
import urllib.error
import urllib.parse
import urllib.request

import bpy
from mathutils import Vector

CAMERA = (0.0, -3.0, 2.2)
LIGHT = (2.0, -1.5, 3.0, 12.0)


def parse_args(argv):
    a = {"gbuf": None, "server": None, "material": "demo", "out": None, "scene": None,
         "size": (512, 512), "tiles": 2.0, "lights": [], "codec": "ZIP", "token": None}
    i = 0
    while i < len(argv):
        k = argv[i]
        v = argv[i + 1] if i + 1 < len(argv) else None
        if v is None:
            sys.exit("nbtf_shade.py: %s needs a value" % k)
        if k == "--gbuf": a["gbuf"] = v
        elif k == "--server": a["server"] = v if "://" in v else "http://" + v
        elif k == "--material": a["material"] = v
        elif k == "-o": a["out"] = v
        elif k == "--scene":
            if v not in ("sphere", "plane"):
                sys.exit("nbtf_shade.py: --scene %s: expected sphere|plane" % v)
            a["scene"] = v
        elif k == "--size":
            w, h = v.lower().split("x")
            a["size"] = (int(w), int(h))
        elif k == "--tiles": a["tiles"] = float(v)
        elif k == "--light":
            f = [float(x) for x in v.split(",")]
            if len(f) not in (3, 4):
                sys.exit("nbtf_shade.py: --light %s: expected X,Y,Z[,I]" % v)
            a["lights"].append(tuple(f) if len(f) == 4 else tuple(f) + (1.0,))
        elif k == "--codec": a["codec"] = v.upper()
        elif k == "--token": a["token"] = v
        else:
            sys.exit("nbtf_shade.py: unknown option %s" % k)
        i += 2
    if not a["gbuf"]:
        sys.exit("nbtf_shade.py: missing --gbuf FILE.exr")
    if a["server"] and not a["out"]:
        sys.exit("nbtf_shade.py: --server needs -o SHADED.exr")
    return a


def look_at(obj, target):
    d = Vector(target) - obj.location
    obj.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()


def build_scene(kind, tiles):
    """The scene of nbtf render --scene sphere|plane: z up, unit size."""
    sc = bpy.context.scene
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    if kind == "plane":
        bpy.ops.mesh.primitive_plane_add(size=2, location=(0, 0, 0))
    else:
        bpy.ops.mesh.primitive_uv_sphere_add(radius=1, location=(0, 0, 0), segments=96, ring_count=48)
        bpy.ops.object.shade_smooth()
    ob = bpy.context.active_object
    # the material repeats `tiles` times, as nbtf render's --tiles
    for loop in ob.data.uv_layers.active.data:
        loop.uv = (loop.uv[0] * tiles, loop.uv[1] * tiles)
    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = "VERTICAL"
    cam.angle = math.radians(40)
    co = bpy.data.objects.new("camera", cam)
    sc.collection.objects.link(co)
    co.location = CAMERA
    look_at(co, (0, 0, 0))
    sc.camera = co


def add_tangent_aov(meshes):
    """Every material of every mesh writes its UV tangent to the AOV
    'tangent' (world space, +u), what the BTF frame's x axis is built from."""
    for ob in meshes:
        if not ob.data.uv_layers:
            sys.exit("nbtf_shade.py: mesh %s has no UV map: a BTF needs uv" % ob.name)
        if not ob.data.materials:
            ob.data.materials.append(bpy.data.materials.new("nbtf"))
        uv = ob.data.uv_layers.active.name
        for i, m in enumerate(ob.data.materials):
            if m is None:
                m = ob.data.materials[i] = bpy.data.materials.new("nbtf")
            m.use_nodes = True
            nt = m.node_tree
            tan = nt.nodes.new("ShaderNodeTangent")
            tan.direction_type = "UV_MAP"
            tan.uv_map = uv
            aov = nt.nodes.new("ShaderNodeOutputAOV")
            aov.name = "tangent"        # Blender 3.4: the node's name is the AOV's
            nt.links.new(tan.outputs["Tangent"], aov.inputs["Color"])


def setup_render(size, codec, path):
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    # one sample per pixel through a tiny box filter: every pass holds the
    # values of one surface point (a filtered normal would not be unit, a
    # filtered uv would straddle seams), and coverage is 0 or 1
    sc.cycles.samples = 1
    sc.cycles.use_denoising = False
    sc.cycles.pixel_filter_type = "BOX"
    sc.cycles.filter_width = 0.01
    sc.cycles.max_bounces = 0
    sc.render.resolution_x, sc.render.resolution_y = size
    sc.render.resolution_percentage = 100
    vl = bpy.context.view_layer
    vl.use_pass_uv = True
    vl.use_pass_normal = True
    vl.use_pass_position = True
    if "tangent" not in [a.name for a in vl.aovs]:
        a = vl.aovs.add()
        a.name = "tangent"
        a.type = "COLOR"
    s = sc.render.image_settings
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"
    s.exr_codec = codec
    sc.render.filepath = os.path.abspath(path)


def scene_lights():
    out = []
    for ob in bpy.context.scene.objects:
        if ob.type == "LIGHT" and ob.data.type == "POINT":
            i = ob.data.energy / (4 * math.pi)
            c = ob.data.color
            p = ob.matrix_world.translation
            out.append((p.x, p.y, p.z, i * c[0], i * c[1], i * c[2]))
    return out


def shade(a, camera, lights):
    light = ";".join(",".join("%.17g" % x for x in l) for l in lights)
    q = urllib.parse.urlencode({"camera": ",".join("%.17g" % x for x in camera), "light": light})
    url = "%s/v1/materials/%s:shade?%s" % (a["server"].rstrip("/"), urllib.parse.quote(a["material"]), q)
    with open(a["gbuf"], "rb") as f:
        body = f.read()
    req = urllib.request.Request(url, data=body, method="POST",
                                 headers={"Content-Type": "image/x-exr"})
    if a["token"]:
        req.add_header("Authorization", "Bearer " + a["token"])
    t0 = time.time()
    try:
        with urllib.request.urlopen(req, timeout=600) as r:
            out = r.read()
            split = r.headers.get("X-Nbtf-Shade-Seconds", "")
    except urllib.error.HTTPError as e:
        msg = e.read().decode("utf-8", "replace")
        try:
            j = json.loads(msg)
            msg = "%s: %s" % (j.get("error"), j.get("detail"))
        except ValueError:
            pass
        sys.exit("nbtf_shade.py: the server refused the G-buffer (HTTP %d): %s" % (e.code, msg))
    dt = time.time() - t0
    with open(a["out"], "wb") as f:
        f.write(out)
    return dt, len(body), len(out), split


def main():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    a = parse_args(argv)
    # no .blend given: Blender's startup scene (a cube) is not ours
    if a["scene"] or not bpy.data.filepath:
        build_scene(a["scene"] or "sphere", a["tiles"])
    if bpy.context.scene.camera is None:
        sys.exit("nbtf_shade.py: the scene has no camera")
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    add_tangent_aov(meshes)
    setup_render(a["size"], a["codec"], a["gbuf"])
    t0 = time.time()
    bpy.ops.render.render(write_still=True)
    t_render = time.time() - t0
    camera = tuple(bpy.context.scene.camera.matrix_world.translation)
    lights = [l[:3] + (l[3],) * 3 for l in a["lights"]] or scene_lights() or [LIGHT[:3] + (LIGHT[3],) * 3]
    info = {"gbuf": a["gbuf"], "size": list(a["size"]), "render_s": round(t_render, 3),
            "camera": list(camera), "lights": [list(l) for l in lights]}
    if a["server"]:
        dt, up, down, split = shade(a, camera, lights)
        info.update({"shaded": a["out"], "shade_s": round(dt, 3), "upload_bytes": up, "reply_bytes": down,
                     "server_s": split})
    print("nbtf_shade.py: " + json.dumps(info), flush=True)


main()
