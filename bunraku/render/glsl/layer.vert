// Shared by the offline renderer (GLSL 330) and the web viewer (GLSL ES 300): the host
// prepends its own #version line. Vertices arrive in the shared [-1,1] frame (y down).
in vec2 a_pos;
in vec2 a_uv;
uniform vec2 u_canvas;  // canvas size in pixels
uniform vec3 u_view;    // zoom, pan x, pan y (NDC); (1, 0, 0) shows the whole canvas
out vec2 v_uv;

void main() {
    float s = 0.5 * max(u_canvas.x, u_canvas.y);
    vec2 px = a_pos * s + 0.5 * u_canvas;                       // canvas pixels, y down
    vec2 ndc = vec2(2.0 * px.x / u_canvas.x - 1.0, 1.0 - 2.0 * px.y / u_canvas.y);
    gl_Position = vec4(ndc * u_view.x + u_view.yz, 0.0, 1.0);
    v_uv = a_uv;
}
