"""``tdcr-nlp explore SCENARIO.yaml``: a local page to move tendons and locks and watch the robot (layer 5).

The explorer starts where the scenario's sequence ends (rest state, then every step, solved as
``tdcr-nlp solve`` does). Each change in the page (a tension slider or typed value, a lock toggled) becomes
one more sequence step, solved by :meth:`SequenceRunner.step` from the current state, so locked lengths,
releases and friction directions behave exactly as in a scenario. A step that does not converge, or bad
input (text, a negative or non-finite tension), is refused with a message in the page and the last good
state is kept. The moves can be exported as a scenario YAML: the original file with the moves appended to
its ``sequence``, which ``tdcr-nlp solve`` reproduces (the same steps from the same rest state).

:class:`ExplorerSession` holds the state and knows nothing of the web; :func:`build_app` is the page (Dash,
which serves it with Flask). The server binds to 127.0.0.1 only.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
import yaml

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceRunner, StepResult
from tdcr_nlp.loading import Step
from tdcr_nlp.model.options import default_rod_length
from tdcr_nlp.scenario import Scenario, read_yaml_file
from tdcr_nlp.solve.compiled import command_solver_options

HOST = "127.0.0.1"


@dataclass(frozen=True)
class MoveOutcome:
    """What one change in the page did.

    Attributes
    ----------
    accepted : bool
        The move was solved and is now the current state.
    message : str
        Why a move was refused (bad input, not converged); empty when accepted.
    solve_time_s : float
        Time of the sequence step [s] (0 when nothing was solved).
    """

    accepted: bool
    message: str
    solve_time_s: float = 0.0


def parse_tension(text: object, name: str) -> tuple[float | None, str]:
    """A tension [N] from page input: ``(value, "")`` or ``(None, problem)`` for text, negative or non-finite."""
    try:
        value = float(str(text).strip())
    except ValueError:
        return None, f"{name}: expected a tension >= 0 N; found {str(text)!r}"
    if not math.isfinite(value) or value < 0:
        return None, f"{name}: expected a finite tension >= 0 N; found {str(text)!r}"
    return value, ""


class ExplorerSession:
    """The explorer's state: the solved sequence so far and the moves made (thread-safe).

    Parameters
    ----------
    scenario : Scenario
        Validated scenario (robot, model, solver, environment and the starting sequence).
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        # unset solver.compiled: compiled C where the build cache has the libraries, as tdcr-nlp solve
        self.runner = SequenceRunner(scenario.robot, scenario.model,
                                     command_solver_options(scenario.solver, scenario.compiled_given))
        self._lock = threading.Lock()
        result = self.runner.run(scenario.steps, scenario.environment)
        self.history: list[StepResult] = [result.rest, *[s for s in result.steps if s.success]]
        self.steps: list[Step] = list(scenario.steps[: len(self.history) - 1])
        self.moves = 0
        self.start_message = "" if result.success else (
            f"the scenario's step {len(self.history)} did not converge ({result.steps[-1].message}); "
            f"exploring from step {len(self.history) - 1}")
        self.compliance = self._compliance(self.current)

    @property
    def current(self) -> StepResult:
        """The current (last accepted) state."""
        return self.history[-1]

    @property
    def tensions(self) -> tuple[float, ...]:
        """Current actuator tensions [N]."""
        return tuple(float(t) for t in self.current.tensions)

    @property
    def locked(self) -> tuple[int, ...]:
        """Currently engaged locks."""
        return tuple(int(d) for d in self.current.locked)

    @property
    def cmi(self) -> float | None:
        """Tip compliance CMI [m/N] of the current state (None where the Jacobian is singular)."""
        return None if self.compliance is None else float(self.compliance.cmi)

    def _compliance(self, step: StepResult):
        try:
            result = compliance(step, self.runner.chain.options.compiled)
        except np.linalg.LinAlgError:  # a singular Jacobian: no compliance to show
            return None
        return result if np.isfinite(result.cmi) else None

    def move(self, tensions: tuple[float, ...], locked: tuple[int, ...]) -> MoveOutcome:
        """Solve one more step with ``tensions`` [N] and engaged ``locked`` disks from the current state."""
        tensions = tuple(float(t) for t in tensions)
        locked = tuple(sorted(int(d) for d in locked))
        bad = [f"tendon {k + 1}: expected a finite tension >= 0 N; found {t!r}"
               for k, t in enumerate(tensions) if not (math.isfinite(t) and t >= 0)]
        if len(tensions) != len(self.scenario.robot.tendons):
            bad.append(f"expected {len(self.scenario.robot.tendons)} tensions; found {len(tensions)}")
        unknown = sorted(set(locked) - set(self.scenario.robot.lock_disks))
        if unknown:
            bad.append(f"locks: expected disks among {list(self.scenario.robot.lock_disks)}; found {unknown}")
        if bad:
            return MoveOutcome(False, "; ".join(bad) + " (state kept)")
        with self._lock:
            if tensions == self.tensions and locked == self.locked:
                return MoveOutcome(True, "")
            loads = self.steps[-1].loads if self.steps else ()
            step = Step(locked=locked, tensions=tensions, loads=loads, label=f"explore {self.moves + 1}")
            index = len(self.history)
            result = self.runner.step(self.current, step, index, self.scenario.environment, first=index == 1)
            if not result.success:
                return MoveOutcome(False, f"step did not converge, state kept: {result.message}", result.solve_time_s)
            self.history.append(result)
            self.steps.append(step)
            self.moves += 1
            self.compliance = self._compliance(result)
            return MoveOutcome(True, "", result.solve_time_s)

    def export_yaml(self) -> str:
        """The scenario file with every accepted move appended to its sequence (``tdcr-nlp solve`` input)."""
        data = copy.deepcopy(read_yaml_file(self.scenario.source))
        if self.scenario.model_auto:  # the explorer solves the scenario's own model: say which
            options = self.scenario.model
            data["model"] = {"locking": options.locking, "rod_points": options.rod_points,
                             "arcs_per_subsegment": options.arcs_per_subsegment}
            if options.balance != "proximal":
                data["model"]["balance"] = options.balance
            if options.rod_length != default_rod_length(options.balance):
                data["model"]["rod_length"] = options.rod_length
        sequence = list(data["sequence"][: len(self.steps) - self.moves])
        for step in self.steps[len(self.steps) - self.moves :]:
            record = {"locked": list(step.locked), "tensions_N": [float(t) for t in step.tensions], "label": step.label}
            if step.loads:
                record["loads"] = [{"disk": w.disk, "force_N": list(w.force), "moment_Nm": list(w.moment)}
                                   for w in step.loads]
            sequence.append(record)
        data["sequence"] = sequence
        data["name"] = f"{self.scenario.name}_explored"
        return yaml.safe_dump(data, sort_keys=False)


# ------------------------------------------------------------------------------------------ the page
def _tension_limit(scenario: Scenario) -> float:
    """Slider range [N]: twice the largest of the 90-degree tension and the scenario's tensions."""
    largest = max([scenario.robot.ninety_degree_tension()] + [t for s in scenario.steps for t in s.tensions])
    return float(np.ceil(2.0 * largest))


def scene_figure(session: ExplorerSession) -> dict:
    """The 3D scene of the current state (a plotly figure dict; the camera is kept between redraws)."""
    from tdcr_nlp.report import scene_traces

    half = session.scenario.robot.length * 1e3 + 10.0
    axes = {f"{a}axis": dict(range=[-half, half], title=dict(text=f"{a} [mm]"), autorange=False) for a in "xyz"}
    camera = dict(eye=dict(x=1.2, y=1.2, z=0.75))
    matrix = session.compliance.matrix if session.compliance is not None else None
    return dict(
        data=scene_traces(session.current, matrix),
        layout=dict(scene=dict(aspectmode="cube", camera=camera, **axes), uirevision="keep", height=620,
                    margin=dict(l=0, r=0, t=10, b=0), legend=dict(orientation="h", x=0.0, y=0.0),
                    meta=dict(n_disks=int(session.scenario.robot.n_disks))),
    )


def readouts(session: ExplorerSession, outcome: MoveOutcome | None, response_s: float) -> dict[str, str]:
    """Texts of the page's readouts (tip [m] in full precision, for a reader of the page and for tests)."""
    step = session.current
    tip = step.tip_position
    solve_ms = (outcome.solve_time_s if outcome else step.solve_time_s) * 1e3
    unsolved = outcome is not None and not outcome.accepted and not outcome.solve_time_s
    solved = "no step solved" if unsolved else f"solve {solve_ms:.1f} ms"
    return {
        "tip-readout": " ".join(repr(float(v)) for v in tip),
        "tip-mm": f"tip ({tip[0] * 1e3:.2f}, {tip[1] * 1e3:.2f}, {tip[2] * 1e3:.2f}) mm",
        "solve-time": f"{solved}, response {response_s * 1e3:.1f} ms (solve + figure)",
        "stability": ("stable" if step.stability.stable else "UNSTABLE")
        + f" (min. eigenvalue {step.stability.min_real_eigenvalue:.3g})",
        "cmi": f"CMI {session.cmi:.4g} m/N" if session.cmi is not None else "CMI: not available",
        "step-count": f"step {step.index} ({session.moves} moves), locked {list(step.locked)}",
    }


def build_app(session: ExplorerSession):
    """The Dash app of the explorer page (``app.server`` is its Flask application)."""
    from dash import ALL, Dash, Input, Output, ctx, dcc, html, no_update

    scenario = session.scenario
    limit = _tension_limit(scenario)
    n_tendons = len(scenario.robot.tendons)
    readout_ids = list(readouts(session, None, 0.0))

    def tendon_row(k: int):
        return html.Div([
            html.Label(f"tendon {k + 1} [N]", style={"width": "7em", "display": "inline-block"}),
            dcc.Input(id={"role": "tension-input", "index": k}, type="text", debounce=True, size="8",
                      className="tension-input",
                      value=f"{session.tensions[k]:.12g}"),
            html.Div(dcc.Slider(id={"role": "tension-slider", "index": k}, min=0.0, max=limit, step=0.01,
                                value=session.tensions[k], marks=None, allow_direct_input=False,
                                tooltip={"placement": "bottom", "always_visible": False}),
                     style={"width": "100%"}),
        ], style={"marginBottom": "0.6em"})

    app = Dash(__name__, title=f"explore {scenario.name}")
    app.layout = html.Div([
        html.H3(f"tdcr-nlp explore: {scenario.name}"),
        html.Div([
            html.Div(dcc.Graph(id="scene", figure=scene_figure(session)), style={"flex": "3", "minWidth": "0"}),
            html.Div([
                html.H4("tendon tensions"),
                *[tendon_row(k) for k in range(n_tendons)],
                html.H4("lock mechanisms (engaged)"),
                dcc.Checklist(id="locks",
                              options=[{"label": f" disk {d}", "value": d} for d in scenario.robot.lock_disks],
                              value=list(session.locked), inline=True),
                html.Div(session.start_message, id="message", style={"color": "crimson", "margin": "0.8em 0"}),
                html.H4("state"),
                html.Div([html.Span("tip [m]: "),
                          html.Span(id="tip-readout", children=readouts(session, None, 0.0)["tip-readout"])]),
                *[html.Div(id=name, children=text) for name, text in readouts(session, None, 0.0).items()
                  if name != "tip-readout"],
                html.Button("export scenario", id="export", style={"marginTop": "1em"}),
                dcc.Download(id="download"),
                html.Pre(id="export-yaml", style={"maxHeight": "14em", "overflow": "auto", "fontSize": "11px"}),
            ], style={"flex": "2", "padding": "0 1em"}),
        ], style={"display": "flex"}),
    ], style={"fontFamily": "sans-serif"})

    @app.callback(
        Output("scene", "figure"),
        Output({"role": "tension-slider", "index": ALL}, "value"),
        Output({"role": "tension-input", "index": ALL}, "value"),
        Output("locks", "value"),
        Output("message", "children"),
        *[Output(name, "children") for name in readout_ids],
        Input({"role": "tension-slider", "index": ALL}, "value"),
        Input({"role": "tension-input", "index": ALL}, "value"),
        Input("locks", "value"),
        prevent_initial_call=True,
    )
    def on_change(slider_values, input_values, locks):
        start = time.perf_counter()
        tensions, message = list(session.tensions), ""
        trigger = ctx.triggered_id
        if isinstance(trigger, dict) and trigger.get("role") == "tension-slider":
            value = slider_values[trigger["index"]]
            tensions[trigger["index"]], message = parse_tension(value, f"tendon {trigger['index'] + 1}")
        elif isinstance(trigger, dict) and trigger.get("role") == "tension-input":
            value = input_values[trigger["index"]]
            tensions[trigger["index"]], message = parse_tension(value, f"tendon {trigger['index'] + 1}")
        if message:
            outcome = MoveOutcome(False, message + " (state kept)")
        else:
            outcome = session.move(tuple(tensions), tuple(locks or ()))
        figure = scene_figure(session) if outcome.accepted else no_update
        texts = readouts(session, outcome, time.perf_counter() - start)
        # send only what differs from the page (fewer components for the browser to re-render)
        sliders = [t if t != v else no_update for t, v in zip(session.tensions, slider_values, strict=False)]
        boxes = [f"{t:.12g}" if parse_tension(v, "")[0] != t else no_update
                 for t, v in zip(session.tensions, input_values, strict=False)]
        checks = list(session.locked) if sorted(locks or ()) != list(session.locked) else no_update
        return (figure, sliders, boxes, checks, outcome.message, *[texts[name] for name in readout_ids])

    @app.callback(Output("export-yaml", "children"), Output("download", "data"), Input("export", "n_clicks"),
                  prevent_initial_call=True)
    def on_export(_clicks):
        text = session.export_yaml()
        return text, dict(content=text, filename=f"{scenario.name}_explored.yaml")

    return app


def make_server(app, port: int = 0):
    """A threaded WSGI server (werkzeug) for ``app`` on 127.0.0.1; ``port=0`` picks a free port."""
    import logging

    from werkzeug.serving import make_server as werkzeug_server

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # no line per request on the terminal
    return werkzeug_server(HOST, port, app.server, threaded=True)
