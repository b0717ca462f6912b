"""Headlight shading for the 3D views: a small three.js ShaderMaterial that keeps vertex colours.

A light object cannot be used: in pythreejs 2.4 with ipywidgets 8 a ``DirectionalLight`` or
``PointLight`` fails to sync ("Error setting state", pythreejs issue 388) and a light that is a
child of the camera fails with "t.on is not a function"; ambient and hemisphere light alone
leave a mesh a flat silhouette. So the light is in the shader: a point light at the eye (a
headlight), evaluated in view space, which follows the camera by construction.

For a fragment with unit normal ``n`` and unit direction ``v`` to the eye (view space), the
colour is ``base * (ambient + diffuse * max(n.v, 0)) + specular * max(n.v, 0) ** shininess``:
Lambert plus Blinn-Phong, whose half vector is ``v`` itself when the light sits at the eye.
On a sphere ``n.v`` falls from 1 at the centre of the picture to 0 at the rim.

Back faces (the inside of a skull seen through an orbit, the underside of an open face
surface) flip their normal and are tinted towards a warm grey, so the inside never looks
like the outside. Morph targets use three.js's own shader chunks (r97: absolute target
positions, up to 8 without morph normals); normals stay those of the first mesh.
"""

from __future__ import annotations

import pythreejs as p3

#: shading strengths (uniforms of the material; change ``material.uniforms`` to retune)
SHADING = {"ambient": 0.22, "diffuse": 0.85, "specular": 0.12, "shininess": 24.0,
           "back_tint": 0.55}

VERTEX_SHADER = """
#include <common>
#include <morphtarget_pars_vertex>
varying vec3 vColor;
varying vec3 vNormal;
varying vec3 vViewPosition;
void main() {
    #include <begin_vertex>
    #include <morphtarget_vertex>
    #include <project_vertex>
    vNormal = normalize(normalMatrix * normal);
    vViewPosition = -mvPosition.xyz;
#ifdef USE_COLOR
    vColor = color;
#else
    vColor = vec3(0.78);
#endif
}
"""

FRAGMENT_SHADER = """
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
uniform float back_tint;
varying vec3 vColor;
varying vec3 vNormal;
varying vec3 vViewPosition;
void main() {
    vec3 n = normalize(vNormal);
    vec3 v = normalize(vViewPosition);
    vec3 base = vColor;
    if (!gl_FrontFacing) {
        n = -n;
        base = mix(base, vec3(0.62, 0.50, 0.44), back_tint);
    }
    float lambert = max(dot(n, v), 0.0);
    float spec = specular * pow(lambert, shininess);
    gl_FragColor = vec4(base * (ambient + diffuse * lambert) + vec3(spec), 1.0);
}
"""


def headlight_material(*, morph_targets: bool = False, wireframe: bool = False,
                       **shading) -> p3.ShaderMaterial:
    """A double-sided ShaderMaterial with vertex colours lit by a headlight.

    Parameters
    ----------
    morph_targets : bool
        Let ``geometry.morphAttributes["position"]`` drive the shape.
    wireframe : bool
        Draw the triangle edges only.
    **shading : float
        Overrides of :data:`SHADING` (``ambient``, ``diffuse``, ``specular``, ``shininess``,
        ``back_tint``).
    """
    unknown = set(shading) - set(SHADING)
    if unknown:
        raise ValueError(f"unknown shading parameter(s) {sorted(unknown)}; "
                         f"known: {', '.join(SHADING)}")
    values = {**SHADING, **shading}
    return p3.ShaderMaterial(
        vertexShader=VERTEX_SHADER, fragmentShader=FRAGMENT_SHADER,
        uniforms={k: {"value": float(v)} for k, v in values.items()},
        vertexColors="VertexColors", side="DoubleSide", morphTargets=morph_targets,
        wireframe=wireframe, lights=False)

