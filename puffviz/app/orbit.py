"""The streamed 3-D picture as a Panel component: an image that reports drags and wheel turns back to Python.

The picture travels as bytes (a JPEG in a binary websocket frame, not base64 text inside the JSON message), and
what it shows (frame number, simulated time, status, camera, ...) travels with it and is written on the image
element as ``data-`` attributes, so the two always agree.

The page shows the picture at its own size (centred) where it has the room, and shrinks it where it has not. So the
browser puts the renderer's pixels on the screen as they are, with no resampling: sharper, and cheaper. Headless
Chromium without a GPU rasters every picture in software; stretched from 1024 to the 1171 pixels of a 1600-pixel
window, a 100,000-particle view ran at 10.1-11.4 pictures a second against 12.8-13.9 at its own size, with the
browser using 0.77 of a core against 0.74 (two alternated pairs of pages on one server).
"""

from __future__ import annotations

import param
from panel.custom import JSComponent

DRAG_DEGREES_PER_PIXEL = 0.4
WHEEL_ZOOM_PER_UNIT = 0.0015     # zoom x exp(-delta x this): one wheel notch (100) is about 14 %


class OrbitImage(JSComponent):
    """The streamed 3-D picture; dragging on it orbits the camera and the mouse wheel zooms.

    The browser adds up pointer movement and wheel steps and sends them at most every 50 ms as ``drag``
    [dx px, dy px, n] and ``wheel`` [delta, n] (n counts the messages, so equal deltas still trigger).
    """

    jpeg = param.Bytes(default=None, allow_None=True, doc="the picture, JPEG bytes")
    meta = param.Dict(default={}, doc="what the picture shows: written on the image as data- attributes")
    drag = param.List(default=[0.0, 0.0, 0], doc="pixels dragged since the last message, and a message count")
    wheel = param.List(default=[0.0, 0], doc="wheel delta since the last message, and a message count")

    _esm = """
export function render({ model }) {
  const img = document.createElement('img');
  img.alt = '3-D view of the puff (drag to orbit, wheel to zoom)';
  img.draggable = false;
  // at its own size where the page has room (one pixel of the picture on one pixel of the screen), smaller where
  // it has not: see the module docstring
  img.style.cssText = 'width: auto; max-width: 100%; height: auto; display: block; margin: 0 auto; cursor: grab; '
    + 'touch-action: none;';
  let url = null;
  const show = () => {
    if (!model.jpeg) { return; }
    const next = URL.createObjectURL(new Blob([model.jpeg], { type: 'image/jpeg' }));
    const old = url;
    url = next;
    img.src = next;
    if (old) { setTimeout(() => URL.revokeObjectURL(old), 1000); }
  };
  const tag = () => {
    for (const [k, v] of Object.entries(model.meta || {})) { img.dataset[k] = String(v); }
  };
  tag();
  show();
  model.on('meta', tag);
  model.on('jpeg', show);
  let last = null, dx = 0, dy = 0, dw = 0, n = 0, timer = null;
  const flush = () => {
    timer = null;
    if (dx || dy) { n += 1; model.drag = [dx, dy, n]; dx = 0; dy = 0; }
    if (dw) { n += 1; model.wheel = [dw, n]; dw = 0; }
  };
  const soon = () => { if (timer === null) { timer = setTimeout(flush, 50); } };
  img.addEventListener('pointerdown', (e) => {
    last = [e.clientX, e.clientY]; img.setPointerCapture(e.pointerId); img.style.cursor = 'grabbing';
    e.preventDefault();
  });
  img.addEventListener('pointermove', (e) => {
    if (last === null) { return; }
    dx += e.clientX - last[0]; dy += e.clientY - last[1]; last = [e.clientX, e.clientY]; soon();
  });
  const up = () => { last = null; img.style.cursor = 'grab'; };
  img.addEventListener('pointerup', up);
  img.addEventListener('pointercancel', up);
  img.addEventListener('wheel', (e) => { e.preventDefault(); dw += e.deltaY; soon(); }, { passive: false });
  return img;
}
"""
