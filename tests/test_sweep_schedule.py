"""The sweep's expected task costs, its longest-expected-first order of ready tasks, and the
progress display (pure functions: no training)."""

from __future__ import annotations

from uncle_bench.engine.sweep import (
    GridProgress,
    GridSpec,
    SweepPlan,
    Task,
    TaskId,
    format_overall,
    plan_sweep,
    schedule_order,
)


def _grid(**changes) -> GridSpec:
    return GridSpec(**{"models": ["scaffold-unet"], "strategies": ["finetune", "ewc"],
                       "sequences": ["synthetic-kitti-nyu_v2-waymo"], "preset": "quick",
                       **changes})


def test_task_costs_are_stage_steps_times_the_datasets_step_cost():
    plan = plan_sweep(_grid())
    costs = {str(t.id): t.cost for t in plan.tasks.values()}
    # an outdoor model (first dataset kitti) trains 150 quick steps per stage; an outdoor step
    # costs 2, an indoor one (nyu_v2) 1; ewc's stage 1 is finetune's (one step's worth: its
    # evaluation)
    assert costs == {"0:1": 300.0, "0:2": 150.0, "0:3": 300.0,
                     "1:1": 2.0, "1:2": 150.0, "1:3": 300.0}
    indoor = plan_sweep(_grid(sequences=["synthetic-nyu_v2-scannet-void"], strategies=["finetune"]))
    assert [t.cost for t in indoor.tasks.values()] == [300.0, 300.0, 300.0]
    assert plan.tasks[TaskId(1, 1)].producer == TaskId(0, 1)
    assert str(TaskId(1, 2)) == "1:2" and TaskId(1, 2).previous == TaskId(1, 1)


def test_priority_is_the_cost_plus_the_longest_chain_that_waits_for_the_task():
    plan = plan_sweep(_grid())
    # 0:1 unblocks its cell (150 + 300) and ewc's reuse (2 + 150 + 300)
    assert plan.priority[TaskId(0, 1)] == 300 + 2 + 150 + 300
    assert plan.priority[TaskId(1, 1)] == 2 + 150 + 300
    assert plan.priority[TaskId(0, 2)] == 150 + 300
    assert plan.priority[TaskId(0, 3)] == 300
    assert sorted(plan.dependents[TaskId(0, 1)]) == [TaskId(0, 2), TaskId(1, 1)]


def _task(cell, stage, cost, deps=()):
    return Task(id=TaskId(cell, stage), cell=cell, stage=stage, plan_key=f"k{cell}{stage}",
                deps=list(deps), cost=cost)


def test_ready_tasks_start_longest_expected_first_then_the_one_that_unblocks_more():
    tasks = [_task(0, 1, 10.0), _task(1, 1, 40.0), _task(2, 1, 10.0), _task(3, 1, 10.0),
             _task(0, 2, 5.0, [TaskId(0, 1)]), _task(2, 2, 5.0, [TaskId(2, 1)]),
             _task(3, 2, 1.0, [TaskId(3, 1), TaskId(2, 1)])]
    plan = SweepPlan(_grid(), [], {t.id: t for t in tasks})
    ready = [t for t in tasks if t.stage == 1]
    order = [str(t.id) for t in schedule_order(ready, plan.priority, plan.dependents)]
    # 1:1 is the longest (40); 0:1 and 2:1 both expect 15 (2:1 unblocks two tasks); 3:1 11
    assert order == ["1:1", "2:1", "0:1", "3:1"]
    assert order == [str(t.id) for t in schedule_order(list(reversed(ready)), plan.priority,
                                                       plan.dependents)]


def test_the_overall_progress_line_counts_tasks_and_scales_the_eta_by_cost():
    assert format_overall(3, 24, 83.0, 250.4) == "[3/24 tasks] elapsed 1:23, ETA 4:10"
    assert format_overall(0, 5, 0.0, None) == "[0/5 tasks] elapsed 0:00, ETA ?"
    assert format_overall(7, 9, 3725.0, 0.0) == "[7/9 tasks] elapsed 1:02:05, ETA 0:00"
    now = [100.0]
    lines: list[str] = []
    progress = GridProgress(lines.append, clock=lambda: now[0])
    for cost in (300.0, 100.0, 600.0):
        progress.add(cost)
    now[0] = 130.0
    progress.task_done("a/finetune stage 1: trained", 29.96, 300.0)
    # 300 of 1000 cost units in 30 s: 700 more take 70 s
    assert lines == ["a/finetune stage 1: trained in 30.0 s", "[1/3 tasks] elapsed 0:30, ETA 1:10"]
    progress.cell_done("a/finetune", "complete", 30.0)
    assert lines[-1] == "a/finetune: run complete (30.0 s of tasks)"
    quiet = GridProgress(None)
    quiet.add(1.0)
    quiet.task_done("x", 1.0, 1.0)
    assert quiet.done == 1 and quiet.overall().startswith("[1/1 tasks]")


def test_a_reuse_that_had_to_train_counts_its_training_cost_in_the_eta():
    # a stage planned as a cache reuse (cost 3) that trained (cost 300): the total grows by the
    # difference, so the ETA is not 100x too long
    now = [0.0]
    progress = GridProgress(None, clock=lambda: now[0])
    for cost in (3.0, 300.0):
        progress.add(cost)
    now[0] = 30.0
    progress.task_done("b/ewc stage 1: trained", 30.0, 300.0, planned=3.0)
    assert progress.total_cost == 600.0 and progress.done_cost == 300.0
    assert progress.eta_s() == 30.0
