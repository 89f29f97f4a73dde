"""`estopmotion pick`: click landmark pairs (template -> scan) in a local web page."""
from __future__ import annotations

import threading
from pathlib import Path

import click

from ..errors import OptionError
from ._common import PATH, check_output_path, load_checked


def _check_out(out: Path, inputs: tuple[Path, ...]) -> None:
    """--out: a .json file name, not a folder or link, writable, and none of the input meshes."""
    from ..fileio import check_not_inputs, check_output_file

    check_output_path(out, (".json",))
    check_not_inputs([out], inputs)
    check_output_file(out, need_bytes=1 << 20)


@click.command()
@click.argument("template", type=PATH)
@click.argument("scan", type=PATH)
@click.option("--landmarks", "landmarks", type=PATH, default=None,
              help="Existing pairs to edit (estopmotion.landmarks/1 JSON; validated against both meshes first).")
@click.option("--out", "out", type=PATH, required=True,
              help="Landmark file the page's Save writes (.json; may be the --landmarks file itself).")
@click.option("--port", type=int, default=0, show_default="a free port",
              help="Port on 127.0.0.1 to serve the page on.")
@click.option("--no-browser", is_flag=True, help="Only print the URL (for scripts, tests and remote shells).")
@click.option("--suggest", is_flag=True,
              help="Offer suggested pairs (as `estopmotion landmarks suggest`) to accept or reject in the page.")
def pick(template: Path, scan: Path, landmarks: Path | None, out: Path, port: int, no_browser: bool,
         suggest: bool = False) -> int:
    """Pick landmark pairs between TEMPLATE and SCAN in the browser, written to --out.

    Serves a page on 127.0.0.1 only showing both meshes side by side: click a point on the
    template, then on the scan, to add a numbered pair; drag markers to move them, undo with
    Ctrl-Z.  Save writes --out (validated: at least three pairs, indices in range, not
    collinear); Done, or Ctrl-C here, stops the server.
    """
    from ..landmarks import load_landmarks
    from ..picker import PickerSession, serve, url_of

    if not 0 <= port <= 65535:
        raise OptionError(f"--port must be 0..65535, got {port}")
    _check_out(out, (template, scan))
    tpl = load_checked(template)
    scn = load_checked(scan)
    initial = load_landmarks(landmarks, tpl.n_vertices, scn.V) if landmarks is not None else None
    suggested = ()
    if suggest:
        from ..correspond import suggest_pairs
        from ..picker import suggestions_for_page

        suggested = suggestions_for_page(suggest_pairs(tpl.V, tpl.F, scn.V, scn.F))
    server = serve(PickerSession(tpl, scn, out, initial, suggested=suggested), port)
    session = server.RequestHandlerClass.session
    url = url_of(server)
    worker = threading.Thread(target=server.serve_forever, name="picker-http", daemon=True)
    how = "done"
    try:
        worker.start()
        click.echo(f"picker: {url} (template {template.name}, scan {scan.name}; Save writes {out}; "
                   "Done in the page or Ctrl-C here to stop)")
        if not no_browser:
            _open_browser(url)
        while not session.done.wait(0.25):
            pass
    except KeyboardInterrupt:  # Ctrl-C is the other documented way to stop
        how = "stopped"
    finally:
        server.shutdown()
        server.server_close()
    with session.lock:  # a Save in flight finishes first
        written = out.exists()
    click.echo(f"picker: {how} ({out} {'holds the last Save' if written else 'not written: nothing was saved'})")
    return 0


def _open_browser(url: str) -> None:
    import webbrowser

    try:
        if not webbrowser.open(url):
            click.echo("picker: no browser found here; open the URL above yourself", err=True)
    except webbrowser.Error:
        click.echo("picker: no browser found here; open the URL above yourself", err=True)
