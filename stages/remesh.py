"""Isotropic remeshing of one labelled mesh with pymeshlab, for hangar's remesh stage.

Protocol (hangar <-> this script):
  python remesh.py JOB.json RESULT.json
JOB.json: {"input": OBJ path, "union": bool, "maxsurfdist_pct": 0.5, "iterations": 3,
           "check_surface_distance": true, "prepass": 0.8,
           "outputs": [{"target_pct": 0.4, "path": OBJ path}, ...]}
The input OBJ groups its faces by part (`g <part>`). With "union", each part's
connected components are united, then the parts (pymeshlab generate_boolean_union; two
shells whose bounding boxes are apart are put side by side, which is what the boolean
gives two shells that do not cut themselves, bit for bit: the 62 variant meshes of the
default and AutoSurf pipelines gave the same bytes both ways); a union that fails leaves
those shells as they are and is reported. The united mesh is put
in an order from its geometry alone, every target is remeshed from it and written as an
OBJ of vertices and faces only: hangar transfers the part labels back in Rust, by nearest
input face.
RESULT.json: {"ok": true, "outputs": [{"path", "faces", "vertices", "seconds", "write_seconds"}],
              "union": {"parts": {...}, "joined": bool, "messages": [...]},
              "seconds": {"import", "read", "union"}}
"check_surface_distance" is MeshLab's checksurfdist: every edge operation is tested
against the surface it remeshes. On the dense input that test is most of the time, so
with "prepass" f > 0 each target t is first remeshed to f*t in 3 iterations without it
(cheap, isotropic, close to the input), and that copy is remeshed to t with the test:
about the same area kept, several times faster (hangar bench remesh).
On failure: exit status 1, a message on stderr, and {"ok": false, "error": ...}.
"""

import json
import sys
import time


def read_obj(path):
    verts, faces, groups, names = [], [], [], []
    current = 0
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("g "):
                name = line[2:].strip()
                if name not in names:
                    names.append(name)
                current = names.index(name)
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
                for k in range(1, len(idx) - 1):
                    faces.append([idx[0], idx[k], idx[k + 1]])
                    groups.append(current)
    return verts, faces, groups, names


def write_obj(path, m):
    v = m.vertex_matrix()
    f = m.face_matrix()
    tmp = path + ".tmp"
    with open(tmp, "w") as out:
        out.write("# remeshed by hangar stages/remesh.py\n")
        for p in v:
            out.write("v %.9g %.9g %.9g\n" % (p[0], p[1], p[2]))
        for t in f:
            out.write("f %d %d %d\n" % (t[0] + 1, t[1] + 1, t[2] + 1))
    import os
    os.replace(tmp, path)


def is_closed(ms, mesh_id):
    ms.set_current_mesh(mesh_id)
    t = ms.get_topological_measures()
    return t.get("boundary_edges", 1) == 0 and t.get("non_two_manifold_edges", 1) == 0


def unite(ms, ml, np, verts, faces, groups, names, messages):
    """One mesh: each part's closed components united, then the parts. Open shells (the
    A-10's engine plates) and shells a boolean rejects are appended unchanged at the end,
    so they never spoil the unions of the closed ones. Returns (mesh id, parts, joined)."""
    V = np.asarray(verts, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int32)
    G = np.asarray(groups)
    united_parts, loose, info = [], [], {}
    joined = True

    def union(a, b, what):
        nonlocal joined
        if apart(ms, np, a, b):
            return merge(ms, a, b)
        try:
            ms.generate_boolean_union(first_mesh=a, second_mesh=b)
            return ms.current_mesh_id()
        except Exception as e:  # kept as a separate shell, and said so
            joined = False
            messages.append("%s: not united (%s); kept as a separate shell" % (what, str(e).splitlines()[-1][:160]))
            loose.append(b)
            return a

    for gi, name in enumerate(names):
        sel = F[G == gi]
        if len(sel) == 0:
            continue
        used, inv = np.unique(sel, return_inverse=True)
        ms.add_mesh(ml.Mesh(V[used], inv.reshape(-1, 3).astype(np.int32)), name)
        ms.meshing_remove_duplicate_vertices()
        base = ms.current_mesh_id()
        ms.generate_splitting_by_connected_components(delete_source_mesh=True)
        comps = []
        i = base + 1
        while ms.mesh_id_exists(i):  # the pieces get the next ids, in order
            comps.append(i)
            i += 1
        if not comps:
            comps = [base]
        closed = [c for c in comps if is_closed(ms, c)]
        for c in comps:
            if c not in closed:
                joined = False
                messages.append("%s: an open shell is not united; kept as it is" % name)
                loose.append(c)
        acc = None
        for c in closed:
            acc = c if acc is None else union(acc, c, name)
        info[name] = {"components": len(comps), "closed": len(closed)}
        if acc is not None:
            united_parts.append(acc)
    acc = None
    for p in united_parts:
        acc = p if acc is None else union(acc, p, "parts")
    for l in loose:
        acc = l if acc is None else merge(ms, acc, l)
    return acc, info, joined


def apart(ms, np, a, b):
    """Whether the bounding boxes of meshes a and b are apart along some axis: then the
    two closed shells cannot meet, their union is the two of them side by side, and the
    boolean (a third of a remesh job on the default pipeline's aircraft) is not needed.
    (The boolean would also resolve a shell that cuts itself; a lone shell never went
    through it either.)"""
    va, vb = ms.mesh(a).vertex_matrix(), ms.mesh(b).vertex_matrix()
    return bool(np.any(va.max(axis=0) < vb.min(axis=0)) or np.any(vb.max(axis=0) < va.min(axis=0)))


def merge(ms, a, b):
    """Concatenates meshes a and b without a boolean: shells apart, and the fallback for
    open shells and those a boolean rejects."""
    import numpy as np
    import pymeshlab as ml
    ma, mb = ms.mesh(a), ms.mesh(b)
    V = np.vstack([ma.vertex_matrix(), mb.vertex_matrix()])
    F = np.vstack([ma.face_matrix(), mb.face_matrix() + ma.vertex_number()])
    ms.add_mesh(ml.Mesh(V, F.astype(np.int32)), "merged")
    return ms.current_mesh_id()


def canonical(ms, ml, np, mesh_id):
    """A copy of mesh `mesh_id` in an order from its geometry alone: vertices sorted by
    position (coincident ones keep their order), each face turned (orientation kept) to start at its lowest vertex, faces
    sorted. The remesher's result follows the order of its input, and the boolean union's
    output order follows libigl's threads; so the remesh reads this copy. Returns its id."""
    m = ms.mesh(mesh_id)
    V, F = m.vertex_matrix(), m.face_matrix().astype(np.int64)
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    rank = np.empty(len(V), dtype=np.int64)
    rank[order] = np.arange(len(V))
    F = rank[F]
    turn = (np.argmin(F, axis=1)[:, None] + np.arange(3)[None, :]) % 3
    F = np.take_along_axis(F, turn, axis=1)
    F = F[np.lexsort((F[:, 2], F[:, 1], F[:, 0]))]
    ms.add_mesh(ml.Mesh(V[order], F.astype(np.int32)), "canonical")
    return ms.current_mesh_id()


def remesh(ms, ml, source, target_pct, iterations, check, job):
    """Remeshes a copy of mesh `source` to `target_pct`; returns the copy's id. Every
    parameter is passed: MeshLab keeps a filter's last values between calls."""
    ms.set_current_mesh(source)
    ms.generate_copy_of_current_mesh()
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations,
        targetlen=ml.PercentageValue(target_pct),
        featuredeg=30.0,
        checksurfdist=check,
        maxsurfdist=ml.PercentageValue(float(job.get("maxsurfdist_pct", 0.5))),
    )
    return ms.current_mesh_id()


def main():
    if len(sys.argv) != 3:
        print("usage: remesh.py JOB.json RESULT.json", file=sys.stderr)
        return 2
    job_path, result_path = sys.argv[1], sys.argv[2]
    result = {"ok": False}
    try:
        with open(job_path) as f:
            job = json.load(f)
        t_import = time.time()
        import numpy as np
        import pymeshlab as ml

        t_read = time.time()
        verts, faces, groups, names = read_obj(job["input"])
        if not faces:
            raise ValueError("the input mesh %s has no faces" % job["input"])
        t_union = time.time()
        ms = ml.MeshSet()
        messages = []
        if job.get("union", True):
            base, parts, joined = unite(ms, ml, np, verts, faces, groups, names, messages)
        else:
            ms.add_mesh(ml.Mesh(np.asarray(verts), np.asarray(faces, dtype=np.int32)), "input")
            base, parts, joined = ms.current_mesh_id(), {}, False
        base = canonical(ms, ml, np, base)
        seconds = {"import": t_read - t_import, "read": t_union - t_read, "union": time.time() - t_union}
        outputs = []
        for out in job["outputs"]:
            t0 = time.time()
            target = float(out["target_pct"])
            check = bool(job.get("check_surface_distance", True))
            prepass = float(job.get("prepass", 0.8))
            source = base
            if prepass > 0:
                source = remesh(ms, ml, base, prepass * target, 3, False, job)
            remesh(ms, ml, source, target, int(job.get("iterations", 3)), check, job)
            m = ms.current_mesh()
            if m.face_number() == 0:
                raise ValueError("target %s%% produced an empty mesh" % out["target_pct"])
            t1 = time.time()
            write_obj(out["path"], m)
            outputs.append({"path": out["path"], "faces": m.face_number(), "vertices": m.vertex_number(),
                            "seconds": t1 - t0, "write_seconds": time.time() - t1})
        result = {"ok": True, "outputs": outputs, "union": {"parts": parts, "joined": joined, "messages": messages},
                  "seconds": seconds}
        return 0
    except Exception as e:  # reported to hangar, which shows it with the job
        result = {"ok": False, "error": "%s: %s" % (type(e).__name__, e)}
        print("remesh.py: " + result["error"], file=sys.stderr)
        return 1
    finally:
        with open(result_path, "w") as f:
            json.dump(result, f)


if __name__ == "__main__":
    sys.exit(main())
