"""Warm starts that keep less than their start promised are solved again cold
(:func:`jaxlift.lift.solve_again_cold`): the rule in a build's chunks and in
``solve --warm-start``, with the solver replaced by stand-ins (no compile: the quick run)."""

import numpy as np


def lift_of(rank, objective, start):
    """A stand-in for a LiftResult of the given rank (2 certified, 1 uncertified, 0 failed)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        converged=rank == 2, solver_converged=rank >= 1, objective=objective, iterations=10,
        solve_time_s=1.0, compile_time_s=0.0, start=start,
    )


def test_a_warm_start_that_keeps_less_than_its_parent_is_solved_cold_too(monkeypatch):
    """solve_chunk: a warm-started lift of a lower rank than its parent's stored lift (here one
    uncertified from a certified parent, one failed from an uncertified one) is solved again
    cold, under the chunk's multi-start, and the better of the two kept with both solves'
    iterations; warm lifts that kept their parent's rank are not re-solved."""
    import jaxlift.lift as lift
    from jaxlift.build import solve_chunk

    calls = []

    def solve_tasks(tasks, config, *, x0=None, duals=None, multi_start=None, **options):
        calls.append((list(tasks), x0 is not None, multi_start))
        if x0 is not None:  # the warm solve of the chunk: ranks 2, 1, 0, 1
            return [lift_of(rank, 1.0, "warm") for rank in (2, 1, 0, 1)]
        return [lift_of(2, 1.5, "perturbed guess 1") for _ in tasks]

    monkeypatch.setattr(lift, "solve_tasks", solve_tasks)
    monkeypatch.setattr(lift, "starting_points", lambda tasks, *_: (np.zeros((len(tasks), 1)), None))
    parents = [lift_of(rank, 1.0, "warm") for rank in (2, 2, 1, 1)]
    out = solve_chunk(["a", "b", "c", "d"], None, batch=4, starts=parents, multi_start="the build's")
    assert calls == [(["a", "b", "c", "d"], True, "the build's"), (["b", "c"], False, "the build's")]
    cold = "perturbed guess 1 after warm"
    assert [r.start for r in out] == ["warm", cold, cold, "warm"]
    assert [r.iterations for r in out] == [10, 20, 20, 10]
    assert [r.objective for r in out] == [1.0, 1.5, 1.5, 1.0]
    assert all(lift.LiftResult.warm_started.fget(r) for r in out)  # what the build counts as n_warm


def test_an_ipopt_build_counts_its_lifts_from_neighbours_as_warm(monkeypatch):
    """solve_chunk with IPOPT: its starts from stored lifts go in without multipliers (IPOPT's
    own lifts have none, so solve_tasks sees a given x0 and names it "given"); the chunk names
    those lifts "warm" — what the build counts as n_warm — and the seed's, from the guess, not."""
    import jaxlift.lift as lift
    from jaxlift.build import solve_chunk

    duals_given = []

    def solve_tasks(tasks, config, *, x0=None, duals=None, **options):
        duals_given.append(duals)
        return [lift_of(2, 1.0, "given") for _ in tasks]

    monkeypatch.setattr(lift, "solve_tasks", solve_tasks)
    monkeypatch.setattr(lift, "starting_points", lambda tasks, *_: (np.zeros((len(tasks), 1)), "duals"))
    out = solve_chunk(["a", "b"], None, batch=2, starts=[lift_of(2, 1.0, "warm"), None], solver="ipopt")
    assert duals_given == [None]
    assert [r.start for r in out] == ["warm", "given"]
    assert [lift.LiftResult.warm_started.fget(r) for r in out] == [True, False]


def test_solve_warm_started_from_the_database_keeps_the_promise_of_the_stored_lifts(monkeypatch):
    """solve_from_database (``solve --warm-start``): a task whose warm starts end of a lower rank
    than the nearest stored lift (uncertified, though at a lower objective) is solved again cold
    and the certified lift kept; a task whose warm start kept the rank is not solved again."""
    import jaxlift.lift as lift
    from jaxlift.prediction import solve_from_database

    class Stored:
        config = None

        def nearest(self, tasks, k=1):
            return np.zeros((len(tasks), 1), int), np.zeros((len(tasks), 1))

        def lift(self, row):
            return lift_of(2, 1.0, "stored")

    calls = []

    def solve_tasks(tasks, config, *, x0=None, duals=None, **options):
        calls.append((list(tasks), x0 is not None))
        if x0 is not None:  # the warm solves: task "a" uncertified, "b" certified
            return [lift_of(1 if t == "a" else 2, 0.9, "warm") for t in tasks]
        return [lift_of(2, 1.2, "guess") for _ in tasks]

    monkeypatch.setattr(lift, "solve_tasks", solve_tasks)
    monkeypatch.setattr(lift, "starting_points", lambda tasks, *_: (np.zeros((len(tasks), 1)), None))
    a, b = solve_from_database(Stored(), ["a", "b"], starts=("nearest",))
    assert calls == [(["a", "b"], True), (["a"], False)]
    assert (a.start, a.objective, a.iterations) == ("guess after warm", 1.2, 20)
    assert (b.start, b.objective, b.iterations) == ("nearest", 0.9, 10)


def test_ipopt_warm_starts_from_the_database_are_named_by_their_start(monkeypatch):
    """solve_from_database with IPOPT (``solve --solver ipopt --warm-start``): the starts go in
    without multipliers, the lift kept is named by the stored lift it started from (not
    "given"), and it counts every start's iterations and time."""
    import jaxlift.lift as lift
    from jaxlift.prediction import solve_from_database

    class Stored:
        config = None

        def nearest(self, tasks, k=1):
            return np.tile(np.arange(k), (len(tasks), 1)), np.zeros((len(tasks), k))

        def lift(self, row):
            return lift_of(2, 1.0, "stored")

    duals_given = []

    def solve_tasks(tasks, config, *, x0=None, duals=None, solver="alm", **options):
        duals_given.append(duals)
        # two starts of one task: the second ("nearest 2") ends lower
        return [lift_of(2, objective, "given") for objective in (0.9, 0.8)]

    monkeypatch.setattr(lift, "solve_tasks", solve_tasks)
    monkeypatch.setattr(lift, "starting_points", lambda tasks, *_: (np.zeros((len(tasks), 1)), "duals"))
    kept = solve_from_database(Stored(), ["a"], starts=("nearest",), nearest=2, solver="ipopt")[0]
    assert duals_given == [None]
    assert (kept.start, kept.objective, kept.iterations, kept.solve_time_s) == ("nearest 2", 0.8, 20, 2.0)
