"""Colours of the harbour's structures from above, shared by the plots (``sgnav.visuals``) and the
recordings' map markers (:mod:`services.recording`)."""

from __future__ import annotations

#: Structure fills by kind (objects are filled with the simulator palette's colour, as rendered).
STRUCTURE_COLOURS = {
    "land": "#c9b98f",
    "quay": "#9a9a9a",
    "dock": "#8b7355",
    "pier": "#8b7355",
    "berth": "#b0b0b0",
    "breakwater": "#7f7f7f",
}
#: Fill of a structure kind without its own colour, and of an object whose colour is not in the palette.
FALLBACK_FILL = "#999999"
