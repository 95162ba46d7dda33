"""The long help texts of the command line (``rmdata eval --help``, ``audit --help``, ``export --help``): prose that
explains a command's output, kept apart so that the command modules stay the parsers and the calls; and what the
commands share in how they print."""

MAX_LISTED = 50  # problems listed one by one, then a count of the rest

EVAL_HELP = """\
Evaluate a policy on its own (no hints) over the paper's tasks; every episode is kept, successes and failures, under
RUN/episodes/<task>[_view<V>]/. RUN/results.json and results.csv give per task (and view) the success rate with
its Wilson 95 % interval, mean rounds and seconds, and the shares of rounds whose answer did not parse or whose goal
was unreachable. Seeds SEED..SEED+EPISODES-1 in every cell, so two policies meet the same initial states; a rerun
into RUN runs only the seeds it lacks. The paper-shaped tables are printed and written as RUN/report.md, .csv and
.png.

  rmdata eval --policy scripted --tasks simpler --episodes 20 --out runs/oracle
  rmdata eval --policy openai --policy-url http://127.0.0.1:8000/v1 --policy-model qwen --tasks metaworld \\
      --view 1,2 --episodes 30 --out runs/qwen
  rmdata eval report runs/oracle runs/qwen [--paper] [--out DIR]     the runs side by side, one row each
"""

AUDIT_HELP = """\
A data-quality report over the episodes of a dataset folder. Each check is a row with the value it measured, its
threshold and a verdict: PASS, WARN, INFO (informs only) or n/a (nothing to measure). Exit code 0 when no row
warns, 1 when one does, 2 when the path is not a dataset folder. Files that do not load are listed and skipped.

  files                 share of episode files that load (threshold 100 %)
  format                share of folded assistant turns that are <think>...</think> then <answer>...</answer>,
                        only whitespace outside (100 %; `rmdata validate --strict` lists the ones that are not)
  target                ACTIONs whose reasoning's "Target: position [..]; ..." line disagrees: position > 1 mm
                        per coordinate (+0.5 mm for the printed decimals), an axis > 2 deg, or the gripper (0);
                        turns with no target line are counted, not judged
  below_table           ACTIONs with z < 0: the table top is z = 0 in every task's world frame (0)
  grasp_axis            grasps (close while the scene's gripper is open) of an elongated part (the nearest in xy
                        within 5 cm, longest side >= 1.3 x shortest, its top at most 5 cm below the gripper)
                        whose binormal is more than 10 deg from perpendicular to its longitudinal axis (0)
  standalone            ACTIONs that open or close the gripper and also move it more than 1 cm: the base prompt
                        makes opening/closing a standalone step (0)
  axis_jumps            share of elongated-part pairs in consecutive rounds where the part stayed put (< 5 mm)
                        but its longitudinal axis turned more than 60 deg, sign-free (<= 0.5 %); a cube's or
                        a ball's axes are not determined by its shape: the detail counts all parts
  size_jumps            share of the same pairs whose size changed more than 5 mm (<= 5 %)
  generic_hints         share of hints that are generic praise; the detail lists every hint kind (<= 20 %)
  mistake_named         share of recorded teacher mistakes whose next hint names the mistake (>= 90 %)
  praise_after_mistake  recorded mistakes answered with generic praise (0)
  unhinted_mistakes     recorded mistakes followed by no hint at all (informs)
  hint_taken_up         share of hinted rounds whose answer (as collected) quotes the hint or speaks of it (>= 90 %)
  hint_echo             folded turns that quote their hint again or speak of a hint, past the hint itself (0)
  hint_truth            hint claims (offsets, heights, axes, how far a part moved, "right over", "could not
                        reach"...) that the stored tables contradict, re-derived from the table of the round
                        the hint opens and the one before: lengths 1 mm, cm 3 mm, axes 2 deg (0)
  hint_voice            share of folded hint lines (the first line of the model's own reasoning) that say
                        "you" or give an order: judged for self-talk forms and scripted hints (0 %); a
                        person's hints folded as typed are reported only
  mistake_variety       recorded mistakes' sizes (restated centre or height vs the table, to the mm): per kind
                        with >= 5, distinct sizes >= 50 %; per seed with >= 4 tasks that erred, no first
                        mistake (round and kind) shared by more of them than chance allows at that schedule's
                        rate over the dataset (binomial tail >= 0.1 %)
  statement_vs_table    restated part rows and gripper line, derived heights (top, bottom, hangs below,
                        surface), orientation lines vs the target (5 deg), shape words (a ball is round),
                        drawer contradictions and the retry sentence's reason, against the table (1 mm) (0)
  repeat_after_failure  rounds that did not reach their goal followed by the same ACTION (1 mm, same gripper, axes
                        within 2 deg) (0)
  templates             reasoning sentences with numbers as # and vectors as [#]: distinct templates, and how
                        many cover half the sentences; warns when the top 10 cover more than 50 % (judged from
                        200 sentences on)
  image_mentions        share of turns whose reasoning refers to the image ("I can see", "occluded"...) (informs)

A short table per task follows: episodes, rounds, success share, rounds with a recorded teacher mistake."""

EXPORT_HELP = """\
Export a dataset folder's episodes (read back through the store, validated on read) for other tools:

  lerobot       a LeRobot v3 dataset (LeRobot's own writer): one frame per round, observation.state and action
                (10-d: position, longitudinal, binormal, gripper), the round's texts as string columns, episode
                metadata in meta/rmdata_episodes.jsonl. Incremental: a rerun adds only new episodes. A new
                export of many files is written by one process per core (--writers), joined at the end.
                  LeRobotDataset("rmdata/episodes", root=OUT)
  rosbag2       ROS 2 bags (MCAP storage, zstd; Humble types), one per episode
  rosbag1       ROS 1 bags (LZ4; Noetic types), one per episode
                  rosbags.highlevel.AnyReader([bag]) reads either
  trl           a Hugging Face dataset (messages + images) for TRL's SFTTrainer (assistant_only_loss)
                  datasets.load_from_disk(OUT / "dataset")
  llamafactory  sharegpt JSON + the dataset_info.json entry LLaMA-Factory reads
  qwen-vl       the JSON of Qwen2.5-VL's fine-tuning scripts (image list + conversations)

The SFT targets export the folded dialogues (hints inside <think>), the images as files beside them. Every export
gets a dataset card (README.md) computed from the episodes it took."""

REFOLD_HELP = """\
Fold a dataset's hints again and write every episode (and those kept apart under failed/) as a new file, with the
same id, into another folder; the source folder is only read, and an episode already in the output is never
replaced. Each file keeps its dialogue as collected; the folded one is computed again from it with today's folding
rule (a hint becomes the first line of the next answer's <think>, its self-talk form where it has one).

With --rewrite-url and --rewrite-model, each typed hint that has no self-talk form is first sent to that
OpenAI-compatible server, with rmdata's fixed rewrite prompt, and its reply, checked (first person, no "you", no
hint or person spoken of, every number kept), is stored beside the typed hint and folded in its place. A reply that
fails a check, or a server that fails, keeps the typed form; the counts are printed and recorded in each episode's
annotator record ("refold").

  rmdata refold episodes --out episodes-refolded
  rmdata refold episodes --out episodes-selftalk --rewrite-url http://127.0.0.1:8000/v1 --rewrite-model qwen
"""
