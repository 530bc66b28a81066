// Which of a run's controls apply to it, by its status, as the server decides them: pause a
// running run, resume or single-step a paused one, stop one that has not ended, reset any run
// the server still holds (an ended one starts again from t = 0), delete any run but the demo.
// A run kept only as its recording (interrupted) can be deleted and nothing else.

/** The most ticks one single-step may take: the server's limit, when its hello does not state it. */
export const MAX_STEP_TICKS = 60000;

const ENDED = ["RUN_STATUS_FINISHED", "RUN_STATUS_FALLEN", "RUN_STATUS_STOPPED"];

/** The actions (pause, resume, step, reset, stop, delete) that `status` allows. */
export function applicableActions(status, { demo = false } = {}) {
  const allowed = new Set();
  if (status === "RUN_STATUS_RUNNING") ["pause", "reset", "stop"].forEach((a) => allowed.add(a));
  else if (status === "RUN_STATUS_PAUSED") ["resume", "step", "reset", "stop"].forEach((a) => allowed.add(a));
  else if (ENDED.includes(status)) allowed.add("reset");
  if (status && !demo) allowed.add("delete");
  return allowed;
}
