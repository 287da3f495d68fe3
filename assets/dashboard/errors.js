// Loaded first: every error the page meets, for people (the banner) and the browser test.
"use strict";
window.__errors = [];
window.addEventListener("error", (e) => {
  window.__errors.push(e.message || "failed to load " + (e.target && (e.target.src || e.target.href)));
}, true);
window.addEventListener("unhandledrejection", (e) => window.__errors.push(String(e.reason)));
