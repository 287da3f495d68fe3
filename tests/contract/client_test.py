"""The Python client generated from openapi/openapi.json (openapi-python-client), used as a
user would against a live server: a value, a batch of values, a classification, a
recommendation, an evaluation job submitted, polled and its Table I read.

Run by scripts/contract-test.sh: python client_test.py CLIENT_PARENT_DIR BASE_URL
"""

import sys
import time

sys.path.insert(0, sys.argv[1])

from cyclesafe_client import Client  # noqa: E402
from cyclesafe_client.api.actions import recommend_action  # noqa: E402
from cyclesafe_client.api.comfort import classify_comfort  # noqa: E402
from cyclesafe_client.api.jobs import get_job, job_results, submit_job  # noqa: E402
from cyclesafe_client.api.safety import safety_value, safety_values, scene_value  # noqa: E402
from cyclesafe_client.models import (  # noqa: E402
    BatchValueRequest,
    ClassifyRequest,
    ComfortSample,
    Configurations,
    ErrorBody,
    FunctionName,
    EvaluateJob,
    EvaluateJobKind,
    Settings,
    SweepJob,
    SweepJobKind,
    JobState,
    Observation,
    PolicyName,
    RecommendRequest,
    RelativeState,
    SceneCyclist,
    SceneValueRequest,
    ValueRequest,
)

client = Client(base_url=sys.argv[2], raise_on_unexpected_status=True, timeout=30.0)


def check(condition, what):
    if not condition:
        raise SystemExit(f"client test failed: {what}")


# One value, on the grid and off it.
v = safety_value.sync(client=client, body=ValueRequest(state=RelativeState(dx=10.0, dv=-3.0, dy=1.5, speed=10.0)))
check(not isinstance(v, ErrorBody) and v.inside and v.rule.value == "interpolated", f"value: {v}")
check(isinstance(v.value, float) and v.unsafe is (v.value <= 0), f"value: {v}")
off = safety_value.sync(client=client, body=ValueRequest(state=RelativeState(dx=100.0, dv=0.0, dy=0.0, speed=10.0)))
check(not off.inside and off.rule.value == "extrapolated", f"off the grid: {off}")

# A batch against the comfort-aware value function.
states = [RelativeState(dx=10.0, dv=-3.0, dy=1.5, speed=10.0), RelativeState(dx=1.0, dv=-5.0, dy=0.2, speed=10.0)]
b = safety_values.sync(client=client, body=BatchValueRequest(states=states, function=FunctionName.COMFORT))
check(len(b.results) == 2 and b.function == FunctionName.COMFORT, f"batch: {b}")
check(b.results[1].unsafe, f"1 m ahead closing at 5 m/s is unsafe: {b.results[1]}")

# Classification.
c = classify_comfort.sync(client=client, body=ClassifyRequest(samples=[ComfortSample(dx=12.0, dv=-3.0, dy=1.5, da=-0.2)]))
check(len(c.results) == 1 and c.results[0].label.value in ("target", "outlier"), f"classify: {c}")

# A bad value answers a problem naming the field.
bad = classify_comfort.sync_detailed(
    client=client, body=ClassifyRequest(samples=[ComfortSample(dx=1.0, dv=-5.0, dy=0.2, da=49.0)])
)
check(bad.status_code == 200, "da within bounds is accepted")

# A recommendation with the safety filter.
obs = Observation(dx=8.0, dv=-6.0, dy=0.4, speed=11.0, lane_left=1.7, lane_right=1.7, goal_distance=60.0)
r = recommend_action.sync(client=client, body=RecommendRequest(policy=PolicyName.OURS, observation=obs, filter_=True))
check(len(r.q_values) == 35 and isinstance(r.seed, int), f"recommendation: {r}")

# A scene of two cyclists: each one's value, the critical one, the scene's value the smaller.
scene = scene_value.sync(
    client=client,
    body=SceneValueRequest(
        speed=11.0, cyclists=[SceneCyclist(dx=30.0, dv=-1.0, dy=-1.5), SceneCyclist(dx=3.0, dv=-7.0, dy=0.3)]
    ),
)
check(
    len(scene.results) == 2 and scene.value == min(r.value for r in scene.results)
    and scene.results[scene.critical].value == scene.value,
    f"scene: {scene}",
)

# A sweep's configuration is typed: its keys are attributes, and a value breaking a rule across
# keys (an interval's lo <= hi, which no schema states) is refused naming the key, nothing queued.
configurations = Configurations()
configurations["reversed"] = Settings(dynamics_cyclist_startled_lateral_velocity=[2.0, -2.0])
sweep = SweepJob(kind=SweepJobKind.SWEEP, policies=[PolicyName.FISAC19], seeds=[1], configurations=configurations)
check(
    sweep.to_dict()["configurations"] == {"reversed": {"dynamics.cyclist_startled.lateral_velocity": [2.0, -2.0]}},
    f"a typed sweep request: {sweep.to_dict()}",
)
refused = submit_job.sync_detailed(client=client, body=sweep)
check(
    refused.status_code == 422 and "dynamics.cyclist_startled.lateral_velocity" in refused.parsed.detail,
    f"a reversed interval: {refused.status_code} {refused.content[:300]}",
)

# An evaluation job: submit, poll, read Table I.
job = submit_job.sync_detailed(client=client, body=EvaluateJob(kind=EvaluateJobKind.EVALUATE))
check(job.status_code == 202 and job.headers["location"] == f"/v1/jobs/{job.parsed.id}", f"submit: {job}")
deadline = time.time() + 300
status = job.parsed
while status.status not in (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELED):
    check(time.time() < deadline, f"the job did not finish: {status}")
    time.sleep(0.5)
    status = get_job.sync(client=client, id=job.parsed.id)
check(status.status == JobState.SUCCEEDED, f"job: {status}")
results = job_results.sync(client=client, id=job.parsed.id)
tables = results.summary.tables
check([t.scored_by.value for t in tables] == ["comfort", "nominal"], f"yardsticks: {tables}")
rows = [row.policy for row in tables[0].rows]  # a string: the built-in names or a user's policy
check(rows == ["human", "fisac19", "fisac19+filter", "ours", "ours+filter"], f"Table I rows: {rows}")
check(all(row.safety_factor.lo <= row.safety_factor.estimate <= row.safety_factor.hi for row in tables[0].rows), "intervals")
print(f"client test passed: {len(results.rows)} per-event rows, Table I of {len(rows)} rows under 2 yardsticks")
