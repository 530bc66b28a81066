// The owner token: the runs this page creates belong to it, not to one connection. It is kept in
// localStorage (one per origin, shared by this origin's tabs) and presented in every hello, so a
// reload, a reconnect or a tab opened again takes the page's runs back before the server's grace
// (Limits.orphanGraceS) runs out and they pause. The server issues it on the first visit.
const STORAGE_KEY = "biped.ownerToken";

/** The token kept for this origin, or "" (none yet, or storage not allowed). */
export function loadOwnerToken() {
  try { return localStorage.getItem(STORAGE_KEY) || ""; } catch { return ""; }
}

/** Keeps `token` (the hello reply's) for this origin's later pages. */
export function keepOwnerToken(token) {
  if (!token) return;
  try { localStorage.setItem(STORAGE_KEY, token); } catch { /* held by the connection only */ }
}

/** Forgets the kept token (one the server refused). */
export function forgetOwnerToken() {
  try { localStorage.removeItem(STORAGE_KEY); } catch { /* nothing kept */ }
}
