#version 330 core
// Triangle-id pass (meshedup.render.pyrender_backend): the face index plus one as 24-bit RGB
// bytes / 255, from the provoking vertex (pyrender_backend.id_colours); 0 is the background.
// Exact: each byte b arrives as b / 255 and an 8-bit target stores round(255 * (b / 255)) = b.
flat in vec4 id_colour;
out vec4 frag_color;

void main()
{
    frag_color = id_colour;
}
