// The API docs: Swagger UI from the package (agent/service/routes/page.py serves its assets),
// started here rather than inline, so the page keeps the service's script-src 'self'.
window.ui = SwaggerUIBundle({
  url: "/api/v1/openapi.json",
  dom_id: "#swagger-ui",
  deepLinking: true,
  presets: [SwaggerUIBundle.presets.apis],
  layout: "BaseLayout",
});
