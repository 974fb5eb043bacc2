// Test-only (tests/test_report.py): measures the laid-out QA report and writes what it found onto <body>.
// The report itself carries no such code; the test adds this script and its hash to a copy's CSP.
window.addEventListener("load",function(){
var out=[],d=document.documentElement,b=document.body;
if(d.scrollWidth>d.clientWidth+1){out.push("page scrolls sideways: "+d.scrollWidth+">"+d.clientWidth);}
var boxes=document.querySelectorAll(".table-box");
for(var i=0;i<boxes.length;i++){var t=boxes[i].firstElementChild;
 if(t.scrollWidth>boxes[i].clientWidth+1){out.push("cut table "+(t.id||i)+": "+t.scrollWidth+">"+boxes[i].clientWidth);}}
var secs=document.querySelectorAll("section");
for(var s=0;s<secs.length;s++){var r=secs[s].getBoundingClientRect(),kids=secs[s].children;
 for(var k=0;k<kids.length;k++){var c=kids[k].getBoundingClientRect();
  if(c.right>r.right+1||c.left<r.left-1){out.push("sticks out of "+secs[s].id+": "+kids[k].tagName);}
  if(k>0){var p=kids[k-1].getBoundingClientRect();if(c.height&&p.height&&c.top<p.bottom-1){out.push("overlap in "+secs[s].id+": "+kids[k-1].tagName+"/"+kids[k].tagName);}}}}
var tiles=document.querySelectorAll(".tile");
for(var a=0;a<tiles.length;a++){var ta=tiles[a].getBoundingClientRect();
 for(var z=a+1;z<tiles.length;z++){var tz=tiles[z].getBoundingClientRect();
  if(ta.left<tz.right-1&&tz.left<ta.right-1&&ta.top<tz.bottom-1&&tz.top<ta.bottom-1){out.push("tiles overlap "+a+"/"+z);}}
 var imgs=tiles[a].querySelectorAll("img");for(var m=0;m<imgs.length;m++){var ib=imgs[m].getBoundingClientRect();
  if(ib.right>ta.right+1){out.push("image outside tile "+a);}}}
var cells=document.querySelectorAll("td,th");
for(var q=0;q<cells.length;q++){if(cells[q].scrollWidth>cells[q].clientWidth+1){out.push("cell text cut: "+cells[q].textContent.slice(0,30));}}
// numbers broken across lines inside a table cell ("6.41e-" / "05"): a range over the number with two line boxes
var wrapped=[],walker=document.createTreeWalker(b,NodeFilter.SHOW_TEXT,null),re=/(?<![\w.])[-+\u2212]?\d[\d.,]*(?:e[-+]?\d+)?( ?%)?/g,numbers=0;
while(walker.nextNode()){var node=walker.currentNode,cell=node.parentElement&&node.parentElement.closest("td,th");
 if(!cell||!cell.getClientRects().length){continue;}var mt;re.lastIndex=0;
 while((mt=re.exec(node.nodeValue))){numbers++;var rg=document.createRange();rg.setStart(node,mt.index);rg.setEnd(node,mt.index+mt[0].length);
  var rs=rg.getClientRects(),tops={},lines=0;for(var x=0;x<rs.length;x++){if(!rs[x].width){continue;}var key=Math.round(rs[x].top);if(!(key in tops)){tops[key]=1;lines++;}}
  if(lines>1){wrapped.push(mt[0]+" in "+(cell.closest("table").id||"table"));}}}
// the smallest SVG text as shown: its font-size times the image's shown width over the SVG's own width
var smallest=1e9,smallestAt="",texts=0,charts=0;
for(var g=0;g<document.images.length;g++){var im=document.images[g],pre="data:image/svg+xml;base64,";
 if(im.src.indexOf(pre)!==0){continue;}var shown=im.getBoundingClientRect().width;if(!shown){continue;}charts++;
 var svg=new DOMParser().parseFromString(atob(im.src.slice(pre.length)),"image/svg+xml").documentElement;
 var scale=shown/parseFloat(svg.getAttribute("width")),base=parseFloat(svg.getAttribute("font-size"))||16,ts=svg.getElementsByTagName("text");
 for(var e=0;e<ts.length;e++){texts++;var px=(parseFloat(ts[e].getAttribute("font-size"))||base)*scale;
  if(px<smallest){smallest=px;smallestAt=(im.alt||g)+": "+ts[e].textContent.slice(0,30);}}}
// the verdict box's per-status counts, each laid out inside the box
var vbox=document.querySelector(".verdict"),counted=[];
if(vbox){var vr=vbox.getBoundingClientRect(),trs=vbox.querySelectorAll("tr[data-status]");
 for(var y=0;y<trs.length;y++){var tr=trs[y].getBoundingClientRect(),inside=tr.width>0&&tr.left>=vr.left-1&&tr.right<=vr.right+1&&tr.top>=vr.top-1&&tr.bottom<=vr.bottom+1;
  counted.push(trs[y].getAttribute("data-status")+"="+(inside?trs[y].querySelector("[data-count]").textContent:"outside"));}}
b.setAttribute("data-numbers-checked",String(numbers));
b.setAttribute("data-wrapped-numbers",wrapped.length?wrapped.slice(0,20).join(" | "):"none");
b.setAttribute("data-svg-charts",String(charts));b.setAttribute("data-svg-texts",String(texts));
b.setAttribute("data-svg-text-min",smallest<1e9?smallest.toFixed(2):"none");b.setAttribute("data-svg-text-min-at",smallestAt);
b.setAttribute("data-verdict-statuses",counted.join(";"));
b.setAttribute("data-layout-checked",String(boxes.length));
b.setAttribute("data-layout-problems",out.length?out.slice(0,20).join(" | "):"none");});
