// Render the math of the pages with the KaTeX files served with the site itself
// (javascripts/katex/), so the equations show offline and when the site is opened from disk.
//
// pymdownx.arithmatex (generic mode) writes inline math as <span class="arithmatex">\(..\)</span>
// and display math as <div class="arithmatex">\[..\]</div>; only those elements are rendered,
// so a dollar sign elsewhere on a page (code, tables of prices) is left alone.
(function () {
  "use strict";

  var options = {
    delimiters: [
      { left: "\\(", right: "\\)", display: false },
      { left: "\\[", right: "\\]", display: true },
    ],
    // Operator names used throughout the docs: sign(x) and sat_h(x) of (10).
    macros: {
      "\\sign": "\\operatorname{sign}",
      "\\sat": "\\operatorname{sat}",
    },
    throwOnError: false,
  };

  function render(root) {
    if (typeof renderMathInElement !== "function") {
      return; // KaTeX did not load: the TeX source stays readable.
    }
    var elements = (root || document).querySelectorAll(".arithmatex");
    for (var i = 0; i < elements.length; i++) {
      renderMathInElement(elements[i], options);
    }
  }

  // mkdocs-material emits document$ on every page load, including instant navigation;
  // without it (another theme, or the script loaded early) render once the page is parsed.
  if (typeof document$ !== "undefined" && document$ && document$.subscribe) {
    document$.subscribe(function () {
      render(document);
    });
  } else if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", function () {
      render(document);
    });
  } else {
    render(document);
  }
})();
