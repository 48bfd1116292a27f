"""The UR5's visual meshes (safety.robot.visual_meshes, read_collada): the triangles assimp reads,
placed where pinocchio places them."""

from pathlib import Path

import numpy as np
import pytest

from safety import InvalidInputError, load_ur5
from safety.robot import find_robot_data, read_collada, visual_meshes


@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")  # numpy.matrix inside pycollada
def test_meshes_are_the_files_triangles_placed_as_pinocchio_places_them():
    """Every triangle, normal and colour as pycollada (an independent COLLADA reader) reads the file,
    each link's mesh where pinocchio's visual model puts it."""
    collada = pytest.importorskip("collada")
    import pinocchio as pin

    robot = load_ur5()
    urdf, _, share = find_robot_data()
    ref = pin.buildGeomFromUrdf(robot.model, str(urdf), pin.GeometryType.VISUAL, package_dirs=[str(share)])
    ours = visual_meshes()
    assert sorted({m.name for m in ours}) == sorted(g.name.rsplit("_", 1)[0] for g in ref.geometryObjects)
    for g in ref.geometryObjects:
        mine = [m for m in ours if m.name == g.name.rsplit("_", 1)[0]]
        assert all(m.joint == g.parentJoint and np.allclose(m.placement, g.placement.homogeneous) for m in mine)
        doc = collada.Collada(g.meshPath)
        prims = [p for geom in doc.scene.objects("geometry") for p in geom.primitives()]
        assert len(prims) == len(mine)
        for p, m in zip(prims, mine):
            assert np.allclose(m.vertices[m.faces], p.vertex[p.vertex_index], atol=1e-7)
            assert np.allclose(m.normals[m.faces], p.normal[p.normal_index], atol=1e-6)
            assert m.color == pytest.approx(tuple(p.material.effect.diffuse))
    for m in ours:  # unit normals, on the outer side of their triangles (the file's winding)
        assert m.normals is not None and np.allclose(np.linalg.norm(m.normals, axis=1), 1, atol=1e-6)
        A, B, C = (m.vertices[m.faces[:, i]] for i in range(3))
        assert np.mean(np.einsum("ij,ij->i", np.cross(B - A, C - A), m.normals[m.faces].mean(1)) > 0) > 0.9


_DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="centimeter" meter="0.01"/><up_axis>Y_UP</up_axis></asset>
  <library_effects><effect id="red-fx"><profile_COMMON><technique sid="t"><phong>
    <diffuse><color>0.8 0.1 0.1 1</color></diffuse></phong></technique></profile_COMMON></effect></library_effects>
  <library_materials><material id="red"><instance_effect url="#red-fx"/></material></library_materials>
  <library_geometries><geometry id="g"><mesh>
    <source id="pos"><float_array id="pa" count="9">0 0 0 10 0 0 0 10 0</float_array>
      <technique_common><accessor source="#pa" count="3" stride="3"/></technique_common></source>
    <source id="nrm"><float_array id="na" count="3">0 0 1</float_array>
      <technique_common><accessor source="#na" count="1" stride="3"/></technique_common></source>
    <vertices id="v"><input semantic="POSITION" source="#pos"/></vertices>
    <{prim} count="1" material="m"><input semantic="VERTEX" source="#v" offset="0"/>
      <input semantic="NORMAL" source="#nrm" offset="1"/>{vcount}<p>0 0 1 0 2 0</p></{prim}>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="s"><node id="n">
    <matrix>1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1</matrix>
    <instance_geometry url="#g"><bind_material><technique_common>
      <instance_material symbol="m" target="#red"/></technique_common></bind_material></instance_geometry>
  </node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""


def test_read_collada_units_up_axis_nodes_and_colour(tmp_path):
    """A hand-made file: centimetres, y up, a node 5 cm along x, one red triangle in the x-y plane."""
    f = tmp_path / "tri.dae"
    f.write_text(_DAE.format(prim="triangles", vcount=""))
    (V, N, F, rgba), = read_collada(f)
    # y up -> z up: (x, y, z) -> (x, -z, y); then centimetres -> metres
    assert np.allclose(V, [[0.05, 0, 0], [0.15, 0, 0], [0.05, 0, 0.10]])
    assert np.allclose(N, [[0, -1, 0]] * 3) and F.tolist() == [[0, 1, 2]]
    assert rgba == pytest.approx((0.8, 0.1, 0.1, 1.0))
    f.write_text(_DAE.format(prim="polylist", vcount="<vcount>3</vcount>"))
    assert np.allclose(read_collada(f)[0][0], V)
    f.write_text(_DAE.format(prim="polylist", vcount="<vcount>4</vcount>"))
    with pytest.raises(InvalidInputError, match="<polylist> of triangles"):
        read_collada(f)
    f.write_text(_DAE.format(prim="polygons", vcount=""))
    with pytest.raises(InvalidInputError, match="mesh file tri.dae.*<polygons>"):
        read_collada(f)
    f.write_text(_DAE.format(prim="triangles", vcount="").replace(
        "<matrix>1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1</matrix>", "<translate>5 0 0</translate>"))
    with pytest.raises(InvalidInputError, match="<translate>"):
        read_collada(f)
    (tmp_path / "no.dae").write_text("not xml")
    with pytest.raises(InvalidInputError, match="COLLADA"):
        read_collada(tmp_path / "no.dae")
    with pytest.raises(InvalidInputError):
        read_collada(Path(tmp_path / "missing.dae"))
