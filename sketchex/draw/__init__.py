"""Drawing strokes over a view (``sketchex draw``).

    picture.py    the view's picture to draw over (PNG; SVG for sketchex snapshot)
    session.py    the experiment, its mesh and views kept warm; a stroke -> its example; save, delete
    server.py     the loopback JSON API and the page
    page.html, app.js, page.css   the page: pointer drawing, the 2D overlay, a canvas 3D panel
"""
