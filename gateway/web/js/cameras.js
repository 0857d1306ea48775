// The camera picker while driving (pure; node tests in tests/web/cameras.test.mjs): each of the task's
// cameras alone, and all of them (up to three) side by side. The worker renders the chosen layout into
// the session's one video track (the `view` message, docs/protocol.md), so nothing here decodes twice.

export const MAX_TILED = 3; // protocol/messages.py MAX_TILED_CAMERAS

// [{id, label, cameras}] for task_info.cameras; a task with one camera has nothing to choose.
export function viewChoices(cameras = []) {
  const names = [...new Set(cameras)];
  if (names.length < 2) return [];
  const tiled = names.slice(0, MAX_TILED);
  return [...names.map((c) => ({ id: c, label: c, cameras: [c] })), { id: "tile", label: tiled.join(" + "), cameras: tiled }];
}

// The message that asks for a choice.
export const viewMessage = (choice) => ({ type: "view", cameras: choice.cameras });

// The picture's aspect ratio (width / height) for a layout of square camera pictures.
export const viewAspect = (choice) => (choice ? choice.cameras.length : 1);
