"""``sq2img app``: a local web page to load, look at, edit and render scenes.

- :mod:`.state`: the page's scene state; every edit is an edit-language line appended to a script
  (no browser, no GL);
- :mod:`.workspace`: loading, views and control images, GLB and downloads, rendering with the one
  view runner (:mod:`sq2img.views`);
- :mod:`.uploads`: a point cloud or mesh upload decomposed as ``sq2img decompose`` splits it;
- :mod:`.progress`: a render's progress and its Stop;
- :mod:`.ui`: the Gradio layout and wiring (Gradio is the optional extra ``app``).
"""

KEEP_HOURS = 24.0
"""Default age (hours) after which an unused page session's folder is removed."""
