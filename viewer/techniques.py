"""The rendering techniques: names on the command line, number keys in the window, shader defines.

The defines select the code path in ``shaders/parallax.glsl`` (see its header) and
``shaders/surface.vert`` (``USE_DISPLACEMENT``). Listed in the window's key order: 1 .. 8, 0 (``cone``),
9 (the reference last).

A *variant* adds toggles to a technique by name, ``TECHNIQUE[+TOGGLE...]``, e.g. ``pom+shadows`` or
``cone+shadows+depth-offset``: ``parallax compare --techniques`` takes them as rows. Toggles
(:data:`TOGGLES`): ``shadows`` (soft self-shadows), ``lod-fade`` (fade to normal mapping with the
mip level), ``depth-offset`` (pixel depth offset; alias ``pdo``); each sets the
:class:`~viewer.settings.RenderSettings` field of the same name (with ``_``).
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import UserError


@dataclass(frozen=True)
class Technique:
    """One way of drawing the surface.

    Attributes
    ----------
    name : str
        Command-line name.
    key : int
        Number key in the window (1 .. 9, 0).
    defines : tuple of str
        Shader defines that select it.
    normal_mapping : bool
        Whether it shades with the normal map (False only for ``flat``).
    layered : bool
        Whether it marches depth layers (min/max layers and the layer keys apply).
    displaced : bool
        The reference: tessellated geometry moved by the depth map, no parallax in the fragment shader.
    high : bool
        The high-poly mesh itself (``HIGH``: only with ``--high``), smooth normals, flat albedo.
    description : str
    """

    name: str
    key: int
    defines: tuple
    normal_mapping: bool = True
    layered: bool = False
    displaced: bool = False
    high: bool = False
    description: str = ""

    @property
    def parallax(self) -> bool:
        """True for the techniques that shift uv in the fragment shader."""
        return any(d in self.defines for d in ("USE_PARALLAX_OFFSET", "USE_STEEP", "USE_POM", "USE_RELIEF", "USE_CONE"))

    @property
    def cone(self) -> bool:
        """True for the technique that reads the cone map."""
        return "USE_CONE" in self.defines


TECHNIQUES = (
    Technique("flat", 1, (), normal_mapping=False, description="albedo with the polygon normal"),
    Technique("normal", 2, (), description="normal mapping, no parallax"),
    Technique(
        "parallax",
        3,
        ("USE_PARALLAX_OFFSET",),
        description="parallax offset, one sample, divide by view z (Kaneko 2001)",
    ),
    Technique(
        "parallax-limited",
        4,
        ("USE_PARALLAX_OFFSET", "USE_OFFSET_LIMIT"),
        description="offset limiting: no divide by view z (Welsh 2004)",
    ),
    Technique(
        "steep",
        5,
        ("USE_STEEP",),
        layered=True,
        description="steep parallax, fixed max layers (McGuire & McGuire 2005)",
    ),
    Technique(
        "steep-adaptive",
        6,
        ("USE_STEEP", "USE_ADAPTIVE_LAYERS"),
        layered=True,
        description="steep parallax, layers mix(max, min, |N.V|)",
    ),
    Technique(
        "pom",
        7,
        ("USE_POM", "USE_ADAPTIVE_LAYERS"),
        layered=True,
        description="parallax occlusion mapping: interpolate at the crossing (Tatarchuk 2006)",
    ),
    Technique(
        "relief",
        8,
        ("USE_RELIEF", "USE_ADAPTIVE_LAYERS"),
        layered=True,
        description="relief mapping: linear then binary search (Policarpo et al. 2005)",
    ),
    Technique(
        "cone", 0, ("USE_CONE",), description="relaxed cone stepping, then a refinement (Policarpo & Oliveira 2007)"
    ),
    Technique(
        "displaced",
        9,
        ("USE_DISPLACEMENT",),
        displaced=True,
        description="reference: tessellated surface displaced by the depth map",
    ),
)

#: the high-poly mesh the asset was baked from, drawn as it is (no maps): the reference a bake is
#: for. Not a number key and not in 'all': it needs the mesh (``--high``); the window's H key.
HIGH = Technique(
    "high",
    -1,
    (),
    normal_mapping=False,
    high=True,
    description="the high-poly mesh itself (--high): smooth normals, flat albedo",
)

TECHNIQUE_NAMES = tuple(t.name for t in TECHNIQUES)
REFERENCE = "displaced"
_BY_NAME = {t.name: t for t in (*TECHNIQUES, HIGH)}


def technique(name: str | Technique) -> Technique:
    """Look a technique up by name (a :class:`Technique` passes through).

    Raises
    ------
    UserError
        For an unknown name, listing the known ones.
    """
    if isinstance(name, Technique):
        return name
    try:
        return _BY_NAME[name]
    except KeyError:
        raise UserError(f"unknown technique {name!r}: use one of {', '.join(TECHNIQUE_NAMES)}") from None


def technique_names(spec: str | None) -> tuple[str, ...]:
    """Parse a comma-separated list of techniques or variants ('all' = every technique, also inside
    a list: ``all,pom+shadows``) into a tuple of names, duplicates dropped."""
    if spec in (None, "", "all"):
        return TECHNIQUE_NAMES
    names = []
    for item in (s.strip() for s in str(spec).split(",") if s.strip()):
        for name in TECHNIQUE_NAMES if item == "all" else (item,):
            variant(name)
            if name not in names:
                names.append(name)
    return tuple(names)


#: variant toggle -> RenderSettings field it turns on
TOGGLES = {"shadows": "shadows", "lod-fade": "lod_fade", "depth-offset": "depth_offset", "pdo": "depth_offset"}


def variant(spec: str | Technique) -> tuple[Technique, dict[str, bool]]:
    """``'pom+shadows'`` -> (the pom :class:`Technique`, ``{'shadows': True}``).

    Returns
    -------
    technique : Technique
    toggles : dict
        RenderSettings field -> True, for each toggle named.

    Raises
    ------
    UserError
        For an unknown technique or toggle, or a toggle that needs parallax on a technique without.
    """
    if isinstance(spec, Technique):
        return spec, {}
    name, *toggles = [part.strip() for part in str(spec).split("+")]
    t = technique(name)
    fields = {}
    for toggle in toggles:
        if toggle not in TOGGLES:
            raise UserError(f"unknown toggle {toggle!r} in {spec!r}: use one of {', '.join(TOGGLES)}")
        if not t.parallax:
            raise UserError(f"{spec!r}: {toggle} works with the parallax techniques, not {t.name}")
        fields[TOGGLES[toggle]] = True
    return t, fields
