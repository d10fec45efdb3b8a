/* The dashboard's shared state: one small store with subscribe/notify.

   Design choice: only what several modules need lives here — the session (token, role,
   mode), the station's system state, the recipes and the selected one, the recipe document
   being edited, the result on screen, whether the page follows new results, and the
   simulator's scenes. Everything else (zoom, the filmstrip's page, the event stream's
   connection, the image cache) stays private to the module that owns it.

   Writes go through set(patch): a key changes when its value is a different one (===), so
   replace an object or an array, never mutate it in place. After all keys of a patch are
   written, every subscriber of a changed key runs once, synchronously, in the order it
   subscribed, and sees the whole new state. */

const state = {
  token: "",          // bearer token the page calls with
  signedIn: false,    // the token was accepted (whoami) and not logged out since
  role: null,         // operator | line | admin
  mode: null,         // simulator | hardware
  stopRole: "line",   // the least role that may Stop and Halt (auth.operator_can_stop)
  system: null,       // GET /api/v1/system
  recipes: [],        // recipe summaries (GET /api/v1/recipes)
  recipe: null,       // id of the selected recipe
  recipeDoc: undefined, // the selected recipe in full (editor, teach wizard); null: none
  shown: null,        // the result on screen
  live: true,         // follow new results (false while browsing the filmstrip)
  scenes: [],         // the simulator's scenes
};

const subscribers = new Map(Object.keys(state).map((k) => [k, new Set()]));

function known(key) {
  if (!subscribers.has(key)) throw new Error(`unknown dashboard state ${JSON.stringify(key)}`);
  return key;
}

/** The current value of one key. */
export function get(key) {
  return state[known(key)];
}

/** Write the keys of `patch`; notify the subscribers of those that changed. */
export function set(patch) {
  const changed = Object.keys(patch).filter((k) => state[known(k)] !== patch[k]);
  for (const k of changed) state[k] = patch[k];
  const due = new Set();
  for (const k of changed) for (const fn of subscribers.get(k)) due.add(fn);
  for (const fn of due) fn(snapshot());
  return changed.length > 0;
}

/** Call fn(state) after every set() that changes one of `keys`; returns the unsubscribe. */
export function subscribe(keys, fn) {
  const list = Array.isArray(keys) ? keys : [keys];
  list.forEach((k) => subscribers.get(known(k)).add(fn));
  return () => list.forEach((k) => subscribers.get(k).delete(fn));
}

/** A shallow copy of the whole state (for subscribers and for debugging). */
export function snapshot() {
  return { ...state };
}

/** The summary of the selected recipe, or undefined. */
export function currentRecipe() {
  return state.recipes.find((r) => r.id === state.recipe);
}
