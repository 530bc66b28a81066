// A download the server refuses (a run longer than its max-csv-rows: 413; too many downloads at
// once: 503; a run it forgot: 404) would only show as a failed download in the browser's list.
// The link is therefore asked first: on a refusal the page shows the server's own answer; on
// success the answer is dropped unread (the server stops its replay when the client goes) and
// the browser downloads the link as usual.

/** Guards the download link `link`; `say(text)` shows a refusal. */
export function guardDownload(link, say) {
  link.addEventListener("click", async (event) => {
    if (link.dataset.checked === "yes") { delete link.dataset.checked; return; }  // the real download
    event.preventDefault();
    const what = link.dataset.download === "csv" ? "the trajectory CSV" : "the summary";
    const abort = new AbortController();
    let response;
    try {
      response = await fetch(link.href, { signal: abort.signal });
    } catch (error) {
      say(`Download of ${what} failed: ${error.message}.`);
      return;
    }
    if (!response.ok) {
      const why = (await response.text().catch(() => "")).trim();
      link.dataset.refused = String(response.status);
      say(`The server refused the download of ${what} (HTTP ${response.status}${response.statusText ? ` ${response.statusText}` : ""})${why ? `: ${why}` : ""}.`);
      return;
    }
    abort.abort();
    delete link.dataset.refused;
    link.dataset.checked = "yes";
    link.click();
  });
}
